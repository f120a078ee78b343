"""Model and training configuration: one dataclass each, named presets, TOML loading.

The named model configs are ``paper`` (the sizes of the ArcPro paper), ``small`` (sized for CPU
training in a few hours) and ``tiny`` (tests, seconds). A training config file (TOML) names a
model preset and may override any of its fields; the resolved configs are written into every
checkpoint so a run explains itself.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class ModelConfig:
    # --- encoder: sparse voxel ResNet -------------------------------------------------------
    voxel_resolution: int = 128            # voxels per unit-cube side
    encoder_channels: tuple[int, ...] = (64, 128, 192, 384, 512)  # one stage each, /2 after each
    encoder_blocks: tuple[int, ...] = (2, 2, 2, 2, 2)             # residual blocks per stage
    stem_channels: int = 32
    norm: str = "batch"                    # "batch" | "layer" (on the active-site features)
    # --- decoder: pre-LN transformer --------------------------------------------------------
    d_model: int = 512
    n_heads: int = 8
    n_layers: int = 12
    d_ff: int = 2048
    dropout: float = 0.1
    fsm_embeddings: bool = True            # add embeddings of the grammar state at each position
    # --- input ------------------------------------------------------------------------------
    max_points: int = 4096                 # larger clouds are subsampled deterministically
    canonical_frame: bool = False          # rotate clouds onto their min-area-rectangle axes
    footprint_tokens: bool = False         # read a building's footprint as memory tokens (arcpro_geo.model.footprint)
    ground_in_frame: bool = False          # the unit frame reaches down to the known ground (training: the program's)

    def __post_init__(self) -> None:
        object.__setattr__(self, "encoder_channels", tuple(int(c) for c in self.encoder_channels))
        object.__setattr__(self, "encoder_blocks", tuple(int(b) for b in self.encoder_blocks))
        if len(self.encoder_channels) != len(self.encoder_blocks) or not self.encoder_channels:
            raise ValueError("encoder_channels and encoder_blocks need one entry per stage")
        if self.voxel_resolution % (2 ** len(self.encoder_channels)):
            raise ValueError(
                f"voxel_resolution {self.voxel_resolution} is not divisible by 2^{len(self.encoder_channels)} "
                "(one halving per encoder stage)"
            )
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if self.norm not in ("batch", "layer"):
            raise ValueError(f"norm must be 'batch' or 'layer', got {self.norm!r}")

    @property
    def final_grid(self) -> int:
        """Side of the encoder's output grid (the memory has at most final_grid^3 cells)."""
        return self.voxel_resolution // 2 ** len(self.encoder_channels)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["encoder_channels"] = list(self.encoder_channels)
        d["encoder_blocks"] = list(self.encoder_blocks)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "ModelConfig":
        return _from_known_fields(cls, d, "ModelConfig fields")


def _from_known_fields(cls, d: dict, what: str):
    """``cls(**d)``, refusing keys that are not fields of the dataclass (named in the error)."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown {what}: {sorted(unknown)}; known: {sorted(known)}")
    return cls(**d)


MODEL_CONFIGS: dict[str, ModelConfig] = {
    # ArcPro paper (supplement "Network structures"): 128^3 -> 4^3 x 512, 12 x 8 x 512 x 2048.
    "paper": ModelConfig(),
    # CPU training (see configs/small.toml for the measurement behind the sizes): 32^3 voxels,
    # three stages down to 4^3, a 3-layer d-192 decoder; 2.3 M parameters.
    "small": ModelConfig(
        voxel_resolution=32, encoder_channels=(16, 32, 64), encoder_blocks=(1, 1, 1), stem_channels=16,
        d_model=192, n_heads=4, n_layers=3, d_ff=768, dropout=0.0, max_points=2048, canonical_frame=True,
    ),
    # Tests: seconds to build, run and overfit.
    "tiny": ModelConfig(
        voxel_resolution=16, encoder_channels=(8, 16), encoder_blocks=(1, 1), stem_channels=8,
        d_model=64, n_heads=4, n_layers=2, d_ff=128, dropout=0.0, max_points=1024, canonical_frame=False,
    ),
}


def model_config(name: str, **overrides) -> ModelConfig:
    if name not in MODEL_CONFIGS:
        raise ValueError(f"unknown model config {name!r}; known: {sorted(MODEL_CONFIGS)}")
    return dataclasses.replace(MODEL_CONFIGS[name], **overrides)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs besides the model (units in the names)."""

    steps: int = 20000
    batch_size: int = 32
    lr_peak: float = 1e-3
    lr_min: float = 1e-7
    lr_start: float = 1e-7
    warmup_steps: int = 500
    weight_decay: float = 0.1
    beta1: float = 0.9
    beta2: float = 0.95
    grad_clip: float = 1.0
    seed: int = 0
    threads: int = 1
    num_workers: int = 1
    checkpoint_minutes: float = 10.0
    log_every_steps: int = 20
    val_every_steps: int = 500
    val_size: int = 128
    val_hd_size: int = 32                  # buildings decoded for validity / Hausdorff distance
    device: str = "auto"                   # "auto" | "cpu" | "cuda"
    generator: str = "arcpro_geo.synth:make_sample"   # "module:function" (seed, cfg) -> Sample
    footprint_dropout: float = 0.2         # share of samples shown without their footprint (footprint_tokens models)
    synth: dict = field(default_factory=dict)         # keyword arguments of SynthConfig

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "TrainConfig":
        return _from_known_fields(cls, d, "[train] options")


@dataclass(frozen=True)
class RunConfig:
    model: ModelConfig
    train: TrainConfig
    model_name: str = "custom"
    grammar: str = "roofs"     # a name of arcpro_geo.dsl.grammar.GRAMMAR_PRESETS: "roofs" | "flat"

    def __post_init__(self) -> None:
        from arcpro_geo.dsl.grammar import grammar_preset

        grammar_preset(self.grammar)  # refuses an unknown name

    @property
    def grammar_spec(self):
        """The :class:`arcpro_geo.dsl.Grammar` this run trains for."""
        from arcpro_geo.dsl.grammar import grammar_preset

        return grammar_preset(self.grammar)

    def to_json(self) -> dict:
        return {"model_name": self.model_name, "grammar": self.grammar, "model": self.model.to_json(),
                "train": self.train.to_json()}

    @classmethod
    def from_json(cls, d: dict) -> "RunConfig":
        # configs written before roofs existed name no grammar: they trained the flat one
        return cls(ModelConfig.from_json(d["model"]), TrainConfig.from_json(d["train"]), d.get("model_name", "custom"),
                   d.get("grammar", "flat"))


def load_run_config(path: str | Path) -> RunConfig:
    """Read a TOML training config::

        [model]            # preset = "small" plus any ModelConfig field as an override
        preset = "small"
        grammar = "roofs"  # the token grammar: "roofs" (arcpro-grammar/2, default) or "flat" (/1)
        [train]            # any TrainConfig field
        steps = 20000
        [train.synth]      # SynthConfig keyword arguments
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: cannot read training config: {e}") from e
    unknown = set(data) - {"model", "train"}
    if unknown:
        raise ValueError(f"{path}: unknown sections {sorted(unknown)} (expected [model] and [train])")
    m = dict(data.get("model", {}))
    preset = m.pop("preset", "small")
    grammar = m.pop("grammar", "roofs")
    try:
        model = model_config(preset, **m)
    except TypeError as e:
        raise ValueError(f"{path}: [model]: {e}") from e
    except ValueError as e:
        raise ValueError(f"{path}: [model]: {e}") from e
    try:
        train = TrainConfig.from_json(dict(data.get("train", {})))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: [train]: {e}") from e
    try:
        return RunConfig(model, train, preset, grammar)
    except ValueError as e:
        raise ValueError(f"{path}: [model] grammar: {e}") from e
