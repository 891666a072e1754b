"""propid's processes (docs/design.md): thin services over core/, joined by Zenoh.

Importing the package sets glibc's allocator up for long-running services
(:mod:`propid.services.allocator`): it has to happen before any thread allocates, so here,
before a submodule imports numpy.
"""

from propid.services import allocator as _allocator

_allocator.configure()
