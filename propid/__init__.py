"""propid: real-time property identification for teleoperated contact tasks."""

__version__ = "0.1.0"
