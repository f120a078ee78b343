"""``BuildingResult``: the verdict every building ends with (ok / degraded / skipped / failed)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Mapping

STATUSES = ("ok", "degraded", "skipped", "failed")


@dataclass(frozen=True)
class BuildingResult:
    """Outcome of one footprint. ``program`` is the core's JSON form (a dict) or None.

    ``reason`` is a short machine code (e.g. ``too_few_points``, ``predict_failed``); ``stage``
    names where it was decided; ``timings_s`` maps stage name -> seconds. ``fallback`` says that
    ``program`` is the LOD1 footprint extrusion (a degraded or failed building that still has a
    model); ``repairs`` lists what the program repair changed in the prediction.
    """

    id: str
    status: str
    reason: str | None = None
    stage: str | None = None
    message: str | None = None
    program: Mapping[str, Any] | None = field(default=None, hash=False)
    timings_s: Mapping[str, float] = field(default_factory=dict, hash=False)
    fit_rmse: float | None = None  # RMSE of the building's points to the model surface (CRS units)
    fit_p90: float | None = None  # 90th percentile of those distances
    tile: str | None = None  # the tiling grid cell, "col_row"
    n_points: int | None = None  # points handed to the model
    fallback: str | None = None  # "lod1" when the program is the footprint extrusion, not the prediction
    source: str | None = None  # where the program came from: "model", "roof_fit" or "lod1"
    repairs: tuple[Mapping[str, Any], ...] = field(default=(), hash=False)  # what the repair changed in the prediction
    #: the compiled model of ``program`` (a ``BuildingModel``) where the pass made it; kept in memory
    #: for the export only (never written: the manifest and programs.jsonl carry the program)
    model: Any = field(default=None, hash=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"BuildingResult {self.id!r}: status must be one of {STATUSES}, got {self.status!r}")
        if self.status != "ok" and not self.reason:
            raise ValueError(f"BuildingResult {self.id!r}: status {self.status!r} needs a reason code")

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "status": self.status, "reason": self.reason, "stage": self.stage,
                "message": self.message, "program": None if self.program is None else dict(self.program),
                "timings_s": dict(self.timings_s), "fit_rmse": self.fit_rmse, "fit_p90": self.fit_p90,
                "tile": self.tile, "n_points": self.n_points, "fallback": self.fallback, "source": self.source,
                "repairs": [dict(r) for r in self.repairs]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "BuildingResult":
        return cls(id=str(d["id"]), status=d["status"], reason=d.get("reason"), stage=d.get("stage"),
                   message=d.get("message"), program=d.get("program"), timings_s=d.get("timings_s") or {},
                   fit_rmse=d.get("fit_rmse"), fit_p90=d.get("fit_p90"), tile=d.get("tile"),
                   n_points=d.get("n_points"), fallback=d.get("fallback"), source=d.get("source"),
                   repairs=tuple(d.get("repairs") or ()))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
