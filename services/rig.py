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
import math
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


#: (value key, std key) of the rig's compliance, as [common] and the estimates name them.
COMPLIANCE_KEYS: tuple[tuple[str, str], ...] = (
    ("arm_compliance", "arm_compliance_std"),
    ("arm_angular_compliance", "arm_angular_compliance_std"),
)


class LearnedCompliance:
    """The arm's compliance as the joint refinement identified it on the last trial, carried
    to the next trial as its prior (it is the arm's, not the trial's): ``common()`` gives
    ``arm_compliance``/``_std`` and ``arm_angular_compliance``/``_std`` in [common]'s form, for
    :func:`rig_segmenter_config` (the live tests and chained estimates use it) and
    :func:`rig_refine_config` (the next refinement's prior)."""

    def __init__(self) -> None:
        self.values: dict[str, float] = {}
        self.trials = 0  # trials it was learned from

    def learn(self, estimates: dict[str, Any]) -> bool:
        """Take the refinement's compliance estimates where identified with a finite,
        positive std (a fixed calibration has none); whether anything was learned."""
        got: dict[str, float] = {}
        for key, std_key in COMPLIANCE_KEYS:
            e = estimates.get(key)
            if not isinstance(e, dict):
                continue
            v, s = e.get("value"), e.get("std")
            if not (isinstance(v, float | int) and isinstance(s, float | int)):
                continue
            if math.isfinite(v) and v >= 0.0 and math.isfinite(s) and s > 0.0:
                got[key], got[std_key] = float(v), float(s)
        if got:
            self.values.update(got)
            self.trials += 1
        return bool(got)

    def common(self) -> dict[str, float]:
        """The learned prior in [common]'s keys (empty before a trial identified it)."""
        return dict(self.values)

    def configs(
        self, core: SegmenterConfig, refine: RefineConfig
    ) -> tuple[SegmenterConfig, RefineConfig]:
        """``core`` and ``refine`` with the learned compliance (as a calibration with std)."""
        prior = self.common()
        return rig_segmenter_config(core, prior), rig_refine_config(refine, prior)
