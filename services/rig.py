"""The rig's calibration applied to the identification configs.

A rig's remote arm is compliant: its encoders lag the tip by the contact force over the arm
stiffness. ``[common] arm_compliance`` (m/N) and ``arm_angular_compliance`` (rad/(N·m))
describe it (services/config.py); the recorder stores ``[common]`` in every archive. Both the
segmenter (``SegmenterConfig.arm_stiffness_*``, which corrects each sample before the window
fits) and the joint refinement (``RefineConfig.compliance``) compensate it; this module is
the one place that turns the rig's values into theirs, for the live service and for
``propid identify``/``report`` of an archive alike.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.refine import RefineConfig


def rig_compliance(
    common: Any, compliance: float | None = None, angular_compliance: float | None = None
) -> tuple[float | None, float | None]:
    """(m/N, rad/(N·m)): the explicit values where given, else ``common``'s
    ``arm_compliance``/``arm_angular_compliance`` (a CommonConfig or its dict form, e.g. an
    archive's stored ``[common]``); None where neither says."""

    def get(k: str) -> Any:
        return common.get(k) if isinstance(common, dict) else getattr(common, k, None)

    c = compliance if compliance is not None else get("arm_compliance")
    a = angular_compliance if angular_compliance is not None else get("arm_angular_compliance")
    return (None if c is None else float(c), None if a is None else float(a))


def rig_refine_config(
    refine: RefineConfig,
    common: Any,
    compliance: float | None = None,
    angular_compliance: float | None = None,
) -> RefineConfig:
    """``refine`` with the rig's compliance (:func:`rig_compliance`) where known: fixed, or
    the prior of an estimated one where ``common`` gives ``arm_compliance_std`` /
    ``arm_angular_compliance_std``; unknown (estimated with RefineConfig's PHANToM-class
    prior) where the rig says nothing."""
    c, a = rig_compliance(common, compliance, angular_compliance)
    changes: dict[str, Any] = {}
    if c is not None:
        changes["compliance"] = c
    if a is not None:
        changes["angular_compliance"] = a
    for key, field in (("arm_compliance_std", "compliance_std"),
                       ("arm_angular_compliance_std", "angular_compliance_std")):  # fmt: skip
        v = common.get(key) if isinstance(common, dict) else getattr(common, key, None)
        if v is not None:
            changes[field] = float(v)
    return dataclasses.replace(refine, **changes) if changes else refine


def rig_segmenter_config(
    core: SegmenterConfig,
    common: Any,
    compliance: float | None = None,
    angular_compliance: float | None = None,
) -> SegmenterConfig:
    """``core`` with arm stiffness 1/compliance from the rig where known (a compliance of 0
    means a rigid arm: no correction); stiffness set explicitly in ``core`` is kept."""
    c, a = rig_compliance(common, compliance, angular_compliance)
    changes: dict[str, Any] = {}
    if core.arm_stiffness_n_per_m is None and c is not None:
        changes["arm_stiffness_n_per_m"] = 1.0 / c if c > 0 else None
    if core.arm_stiffness_nm_per_rad is None and a is not None:
        changes["arm_stiffness_nm_per_rad"] = 1.0 / a if a > 0 else None
    return dataclasses.replace(core, **changes) if changes else core
