"""Configuration of the procedural synthesiser: every range it samples from, in one frozen value.

Defaults reproduce the paper's training augmentation (§5.1 and the supplement): 200-2000 points,
5N surface samples with random face weights, 10-50 % incompleteness, 0.02 noise (unit cube), no
ground and no outliers (airborne, segmented input). :data:`PRESETS` adds an airborne-LiDAR variant
(roofs dense, walls sparse) and an SfM variant (ground points and clutter, the supplement's
"multi-view aerial images").

Lengths are metres (``*_m``); fractions are of the building's extent (the largest side of its
axis-aligned bounding box, which is what the unit-cube normalisation divides by) unless the name
says otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

from ..dsl.grammar import GRAMMAR
from ..dsl.program import ROOF_TYPES

#: Version of the generator's behaviour: bump it when the same seed and configuration start to
#: give different samples, so that a training run can record which data it saw.
SYNTH_VERSION = "arcpro-synth/2"  # 2: pitched roofs (``pitched_roofs=False`` gives /1's samples)

#: The six architectural tree modes and their default sampling ratios (see docs/synthesis.md).
MODE_NAMES = ("single", "stacked", "podium_tower", "podium_towers", "multi_branch", "multi_root")
DEFAULT_MODE_WEIGHTS = (
    ("single", 0.20),
    ("stacked", 0.20),
    ("podium_tower", 0.15),
    ("podium_towers", 0.15),
    ("multi_branch", 0.15),
    ("multi_root", 0.15),
)
#: Roof type ratios (see arcpro_geo/synth/roofs.py): small residential volumes, large or tall
#: blocks, and the annexes of multi_root buildings.
ROOF_SMALL_WEIGHTS = (("flat", 0.15), ("gable", 0.45), ("hip", 0.25), ("shed", 0.05), ("pyramid", 0.10))
ROOF_LARGE_WEIGHTS = (("flat", 0.80), ("gable", 0.08), ("hip", 0.07), ("shed", 0.05))
ROOF_ANNEX_WEIGHTS = (("flat", 0.40), ("shed", 0.45), ("gable", 0.15))

#: Procedural root footprint kinds and their default ratios.
FOOTPRINT_KINDS = ("rect", "L", "T", "U", "Z", "rectilinear", "convex", "concave")
DEFAULT_FOOTPRINT_WEIGHTS = (
    ("rect", 0.22),
    ("L", 0.14),
    ("T", 0.10),
    ("U", 0.10),
    ("Z", 0.08),
    ("rectilinear", 0.12),
    ("convex", 0.14),
    ("concave", 0.10),
)


@dataclass(frozen=True)
class SynthConfig:
    """All ranges are closed ``(lo, hi)`` intervals sampled uniformly unless noted."""

    # --- point cloud size --------------------------------------------------------------------
    n_points: tuple[int, int] = (200, 2000)  # N, total points returned (building + ground + outliers)

    # --- tree structure ----------------------------------------------------------------------
    mode_weights: tuple[tuple[str, float], ...] = DEFAULT_MODE_WEIGHTS
    max_layers: int = 16  # <= GRAMMAR.max_layers
    max_vertices: int = 16  # per contour, <= GRAMMAR.max_vertices

    # --- root footprints ---------------------------------------------------------------------
    footprint_weights: tuple[tuple[str, float], ...] = DEFAULT_FOOTPRINT_WEIGHTS
    footprint_size_m: tuple[float, float] = (6.0, 60.0)  # longest bbox side, sampled log-uniformly
    footprint_paths: tuple[str, ...] = ()  # real footprint files (GeoJSON/GPKG/...), optional
    footprint_bank_prob: float = 0.5  # P(real footprint) when footprint_paths is not empty
    footprint_simplify_m: float = 0.3  # Douglas-Peucker tolerance for real footprints

    # --- heights -----------------------------------------------------------------------------
    storey_height_m: tuple[float, float] = (2.8, 3.6)
    total_height_m: tuple[float, float] = (3.0, 60.0)  # ground to the highest roof
    ground_z_m: tuple[float, float] = (-5.0, 50.0)

    # --- roofs (arcpro_geo/synth/roofs.py) ----------------------------------------------------
    pitched_roofs: bool = True  # False: every roof flat, the samples of arcpro-synth/1
    roof_small_weights: tuple[tuple[str, float], ...] = ROOF_SMALL_WEIGHTS
    roof_large_weights: tuple[tuple[str, float], ...] = ROOF_LARGE_WEIGHTS
    roof_annex_weights: tuple[tuple[str, float], ...] = ROOF_ANNEX_WEIGHTS
    roof_small_area_m2: float = 250.0  # a leaf at most this large ...
    roof_small_height_m: float = 15.0  # ... with its eaves at most this high is "small residential"
    roof_pitch_deg: tuple[float, float] = (15.0, 60.0)
    roof_ridge_long_prob: float = 0.7  # P(ridge along the longest edge) vs across it
    dormer_prob: float = 0.4  # P(dormers) on a small gable or hip on a rectangle

    # --- contour validator (paper §5.1) ------------------------------------------------------
    min_angle_deg: float = 20.0  # corner angle between adjacent edges, convex or reflex
    max_angle_deg: float = 160.0
    max_edge_ratio: float = 10.0  # longest / shortest edge (strictly less)
    child_area_frac: tuple[float, float] = (0.15, 0.85)  # child area / parent area
    max_attempts: int = 12  # tries per generation step before falling back (never hangs)
    min_feature_frac: float = 0.02  # edges, clearances, insets >= this share of the extent (0: off)

    # --- surface sampling --------------------------------------------------------------------
    oversample: int = 5  # 5N points are drawn on the visible surface before dropping
    face_weight: tuple[float, float] = (0.2, 1.0)  # random per-face density factor
    wall_weight: tuple[float, float] = (1.0, 1.0)  # extra factor for all walls of a sample
    incomplete_ratio: tuple[float, float] = (0.1, 0.5)  # share of the 5N points dropped in holes
    incomplete_anchors: tuple[int, int] = (1, 4)  # number of hole centres

    # --- noise -------------------------------------------------------------------------------
    noise_scale: float = 0.02  # max displacement per axis, as a fraction of the extent
    perlin_prob: float = 0.5  # P(smooth Perlin-like field) vs P(independent uniform noise)
    perlin_cells: tuple[int, int] = (2, 6)  # lattice cells across the extent

    # --- scene clutter (SfM) -----------------------------------------------------------------
    ground_prob: float = 0.0  # P(a sample has ground points)
    ground_frac: tuple[float, float] = (0.1, 0.3)  # share of N that is ground
    ground_margin: tuple[float, float] = (0.1, 0.5)  # footprint hull/bbox expansion (of extent)
    outlier_prob: float = 0.0  # P(a sample has outliers: trees, cars, scattered points)
    outlier_frac: tuple[float, float] = (0.02, 0.1)  # share of N that is outliers

    def __post_init__(self) -> None:
        # configurations also come from TOML/JSON, where pairs are lists: store tuples so the
        # value stays hashable (it keys the footprint-bank cache) and compares equal
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list) or (isinstance(v, tuple) and any(isinstance(x, list) for x in v)):
                object.__setattr__(self, f.name, _tuplify(v))
        _check_range("n_points", self.n_points, 3)
        if not 1 <= self.max_layers <= GRAMMAR.max_layers:
            raise ValueError(f"max_layers must be in 1..{GRAMMAR.max_layers} (grammar limit), got {self.max_layers}")
        if not 4 <= self.max_vertices <= GRAMMAR.max_vertices:
            raise ValueError(f"max_vertices must be in 4..{GRAMMAR.max_vertices} (grammar limit), got {self.max_vertices}")
        _check_weights("mode_weights", self.mode_weights, MODE_NAMES)
        _check_weights("footprint_weights", self.footprint_weights, FOOTPRINT_KINDS)
        for name in ("roof_small_weights", "roof_large_weights", "roof_annex_weights"):
            _check_weights(name, getattr(self, name), ROOF_TYPES)
        _check_range("roof_pitch_deg", self.roof_pitch_deg, 1.0, 80.0)
        if self.roof_small_area_m2 < 0 or self.roof_small_height_m < 0:
            raise ValueError("roof_small_area_m2 and roof_small_height_m must be >= 0")
        for name in ("footprint_size_m", "storey_height_m", "total_height_m"):
            _check_range(name, getattr(self, name), 1e-6)
        _check_range("ground_z_m", self.ground_z_m, None)
        _check_range("child_area_frac", self.child_area_frac, 0.0, 1.0)
        _check_range("face_weight", self.face_weight, 0.0)
        _check_range("wall_weight", self.wall_weight, 0.0)
        _check_range("incomplete_ratio", self.incomplete_ratio, 0.0, 0.9)
        _check_range("incomplete_anchors", self.incomplete_anchors, 1)
        _check_range("perlin_cells", self.perlin_cells, 1)
        _check_range("ground_frac", self.ground_frac, 0.0, 0.5)
        _check_range("ground_margin", self.ground_margin, 0.0)
        _check_range("outlier_frac", self.outlier_frac, 0.0, 0.5)
        if not 0.0 < self.min_angle_deg < self.max_angle_deg < 180.0:
            raise ValueError("need 0 < min_angle_deg < max_angle_deg < 180")
        if self.max_edge_ratio <= 1.0 or self.max_attempts < 1 or self.oversample < 1:
            raise ValueError("need max_edge_ratio > 1, max_attempts >= 1, oversample >= 1")
        for name in ("footprint_bank_prob", "perlin_prob", "ground_prob", "outlier_prob", "roof_ridge_long_prob", "dormer_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if not 0.0 <= self.min_feature_frac < 0.2:
            raise ValueError(f"min_feature_frac must be in [0, 0.2), got {self.min_feature_frac}")
        if self.noise_scale < 0:
            raise ValueError(f"noise_scale must be >= 0, got {self.noise_scale}")
        object.__setattr__(self, "footprint_paths", tuple(str(p) for p in self.footprint_paths))

    def with_(self, **changes) -> "SynthConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def _tuplify(v):
    return tuple(_tuplify(x) for x in v) if isinstance(v, (list, tuple)) else v


def _check_range(name, rng, lo_min=None, hi_max=None) -> None:
    if len(rng) != 2 or not rng[0] <= rng[1]:
        raise ValueError(f"{name} must be a (lo, hi) pair with lo <= hi, got {rng!r}")
    if lo_min is not None and rng[0] < lo_min:
        raise ValueError(f"{name} must start at >= {lo_min}, got {rng!r}")
    if hi_max is not None and rng[1] > hi_max:
        raise ValueError(f"{name} must end at <= {hi_max}, got {rng!r}")


def _check_weights(name, pairs, known) -> None:
    total = 0.0
    for key, w in pairs:
        if key not in known:
            raise ValueError(f"{name}: unknown entry {key!r}; known: {', '.join(known)}")
        if w < 0:
            raise ValueError(f"{name}: weight of {key} is negative")
        total += w
    if total <= 0:
        raise ValueError(f"{name}: weights sum to zero")


#: The default configuration (the paper's augmentation), shared as the default argument.
DEFAULT_CONFIG = SynthConfig()

#: Named configurations: ``paper`` (the defaults), ``airborne`` (airborne LiDAR look: roofs dense,
#: walls sparse, segmented so no ground) and ``sfm`` (photogrammetric clouds that were not
#: segmented: ground around the footprint, trees/cars/scattered outliers) and ``flat`` (every roof
#: flat: the samples of ``arcpro-synth/1``).
PRESETS: dict[str, SynthConfig] = {
    "paper": DEFAULT_CONFIG,
    "airborne": SynthConfig(wall_weight=(0.01, 0.12), noise_scale=0.01),
    "sfm": SynthConfig(ground_prob=0.9, outlier_prob=0.8),
    "flat": SynthConfig(pitched_roofs=False),
}


def preset(name: str, **changes) -> SynthConfig:
    """A named configuration, optionally with some fields changed."""
    if name not in PRESETS:
        raise ValueError(f"unknown synthesis preset {name!r}; known: {', '.join(PRESETS)}")
    return replace(PRESETS[name], **changes) if changes else PRESETS[name]


def config_to_json(cfg: SynthConfig) -> dict:
    return {f.name: getattr(cfg, f.name) for f in fields(cfg)}
