"""Reconstruction configs: typed dataclasses, YAML presets, strict keys.

Every hyperparameter of the paper's Appendices B and C (coarse and refinement stages) has a named field. A preset is a
YAML file inside the package, `recon/presets/<name>.yaml` (by name, read with importlib.resources so that a built wheel
carries them), or any path; unknown keys are errors that name the key.

The dataclasses are the one description of a config: a field's type is what a value must be (a `Literal[...]` lists
the allowed strings), its `range` metadata (`bounded`) the interval a number must lie in (finite and >= 0 when a
numeric field names none), and a section's `HINTS` the keys people reach for that it spells otherwise. The loader and
`--set` read them from the fields.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import MISSING, dataclass, field
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, ClassVar, Literal

import yaml

from recon.files import atomic_write

PRESET_SUFFIXES = (".yaml", ".yml")


def preset_dir() -> Traversable:
    """The packaged presets (`recon/presets/`), wherever the package is installed."""
    return resources.files("recon").joinpath("presets")


DEFAULT_RANGE = (0, None, False)  # a numeric field without `bounded`: finite and >= 0


def bounded(
    lo: float | None = 0,
    hi: float | None = None,
    *,
    default: Any = MISSING,
    default_factory: Any = MISSING,
    above: bool = False,
    pair: bool = False,
) -> Any:
    """A numeric field (or list of numbers) that must lie in lo..hi (None: unbounded that side; above: > lo, not
    >= lo); pair: a [low, high] list with low <= high. The range is the field's `metadata["range"]`."""
    meta = {"range": (lo, hi, above), "pair": pair}
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class ModelConfig:
    """The Gaussian model and how it starts."""

    num_gaussians: int = bounded(1, default=30000)
    feature_dim: int = bounded(1, default=8)  # D_f, the instance-feature dimension
    # "visual_hull" (inside every view's masks), "random" (uniform in the workspace) or "belief" (on the built-in
    # prior's believed solids plus the visual hull within belief_band of them; features one direction per instance)
    init: Literal["visual_hull", "random", "belief"] = "visual_hull"
    init_opacity: float = bounded(0, 1, default=0.1, above=True)
    belief_band: float = 0.015  # metres (= prior.outside_margin): hull points this close outside a solid start too
    # at least this share of the Gaussians start in the visual hull, off the solids
    belief_hull_fraction: float = bounded(0, 1, default=0.2)
    # initial scale = factor x mean distance to the 3 nearest neighbours
    init_scale_factor: float = bounded(default=1.0, above=True)


@dataclass
class OptimConfig:
    """Adam learning rates per parameter group (metres for means, log-space for scales)."""

    lr_means: float = 5e-4
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_opacities: float = 5e-2
    lr_colors: float = 1e-2
    lr_features: float = 5e-2


@dataclass
class StrategyConfig:
    """Densification and pruning (3DGS rules), as a strategy object runs them."""

    densify_start: int = 100  # first iteration at which Gaussians are cloned, split and pruned
    densify_stop: int = 700  # no densification from this iteration on
    densify_every: int = bounded(1, default=100)
    grad_threshold: float = 0.0002  # mean screen-space gradient norm (normalised image coordinates)
    clone_scale: float = 0.01  # fraction of the workspace extent: smaller Gaussians clone, larger split
    prune_opacity: float = bounded(0, 1, default=0.005)
    prune_scale: float = 0.1  # fraction of the workspace extent
    max_gaussians: int = bounded(1, default=60000)
    prune_outside_workspace: bool = True


@dataclass
class CoarseConfig:
    """The coarse stage's schedule (Appendix B): render-weight ramp, feature losses switched on late."""

    HINTS: ClassVar[dict[str, str]] = {"steps": "did you mean 'coarse.iterations'?"}  # keys it spells otherwise

    iterations: int = 1000
    render_weight_start: float = 500.0
    render_weight_end: float = 1000.0
    render_ramp_begin: int = 100
    render_ramp_end: int = 400
    mask_weight: float = 500.0  # alpha against the union of the instance masks
    feature_losses_start: int = 500
    contrastive_weight: float = 0.001
    sifr_weight: float = 0.0001
    spatial_weight: float = 0.0  # CGC's spatial-similarity regulariser (the CGC baseline turns it on)
    guidance_weight: float = 0.1  # lambda_Zero123 for a Guidance that is not NoGuidance
    contrastive_pixels: int = bounded(1, default=4096)  # pixels sampled per view for the contrastive loss
    include_background: bool = False  # background pixels as a contrastive class (they render no Gaussians here)
    sifr_metric_d: float = 100.0  # G = R diag(d, 1, 1) R^T
    # SIFR is evaluated in coordinates of this length (metres). The paper's scenes are normalised;
    # in metres dF/dx is ~1/(2 mm) and SIFR swamps the contrastive loss by ~1e4 at the paper's weights.
    sifr_length_unit: float = bounded(default=0.01, above=True)
    sifr_neighbours: int = bounded(1, default=16)
    sifr_samples: int = bounded(1, default=2048)  # centres per iteration at which SIFR is evaluated
    spatial_samples: int = bounded(1, default=512)
    spatial_neighbours: int = bounded(1, default=5)
    knn_every: int = bounded(1, default=50)  # iterations between neighbour-list rebuilds
    background: Literal["random", "black", "white"] = "random"  # "random" per iteration, or "black" / "white"
    # Coarse to fine: the first low_resolution_until iterations fit the views resized to low_resolution (long side).
    low_resolution: int = 0  # 0: every iteration at the full resolution
    low_resolution_until: int = 0
    # Stop before `iterations` once the loss stops falling (recon.training.Plateau): from min_iterations on, when
    # the mean loss of the last plateau_window iterations is under plateau_tolerance below the window before.
    plateau_window: int = 0  # 0: always run all iterations
    plateau_tolerance: float = 0.01
    plateau_min_iterations: int = 0


_PRIOR_IS_GUIDANCE = "the scene prior is the top-level key guidance: none, builtin (the shelf prior) or zero123"


@dataclass
class PriorConfig:
    """The built-in shelf prior (recon.priors.shelf): symmetric belief solids, free space, support."""

    HINTS: ClassVar[dict[str, str]] = {"kind": _PRIOR_IS_GUIDANCE, "name": _PRIOR_IS_GUIDANCE}

    start: int = 100  # iteration (counted across both stages) from which the prior acts
    views: int = bounded(1, default=2)  # novel cameras per iteration
    resolution: int = bounded(8, 4096, default=64)
    fov_deg: float = bounded(0, 180, default=40.0, above=True)
    camera_margin: float = bounded(default=1.15, above=True)  # camera distance = margin x belief radius / sin(fov / 2)
    elevation_range_deg: list[float] = bounded(-90, 90, default_factory=lambda: [0.0, 60.0], pair=True)
    alpha_weight: float = 1000.0  # novel-view alpha MSE against the belief render
    depth_weight: float = 100.0  # relative depth L1 where model and belief are both opaque
    free_space_weight: float = 100.0  # opacity of Gaussians an input view sees as background
    support_weight: float = 100.0  # opacity x distance (in length_unit) below the board / outside the walls
    length_unit: float = bounded(default=0.01, above=True)
    # auto (a solid of revolution unless a box explains the silhouettes better), rotational, box, prism, mirror,
    # central or hull: see recon.priors.shelf
    symmetry: Literal["auto", "rotational", "box", "prism", "mirror", "central", "hull"] = "auto"
    grid_cell: float = bounded(default=0.002, above=True)  # metres: cross-sections are computed on this grid
    slice_height: float = bounded(default=0.01, above=True)
    sample_spacing: float = bounded(default=0.005, above=True)  # metres between belief surface samples
    min_radius: float = 0.004  # a slice whose cross-section holds no circle this large is not solid
    min_unoccluded_slices: int = 3  # fewer slices seen whole by every view: fit the axis to the generous region
    # A cell a view sees as an instance whose mask touches this one's counts as possibly this one (hidden behind
    # it) in that view's part of the hull; off: only this instance's own pixels (and outside the frame) count.
    occlusion_aware: bool = True
    outside_weight: float = 100.0  # opacity x distance (length_unit) beyond outside_margin from every belief
    outside_margin: float = 0.015
    scene_view: bool = True  # one novel camera per iteration sees all beliefs (catches far ghosts)
    camera_bank: int = 0  # > 0: novel cameras drawn from this many fixed ones per solid, belief renders kept
    floor_z: float | None = bounded(None, None, default=None)  # the board height; None = the workspace's lower z


@dataclass
class DiffusionConfig:
    """Zero123 (view-conditioned) and Stable Diffusion (text) score distillation from local folders."""

    zero123_path: str | None = None  # diffusers layout; None = $DREAMGRASP_ZERO123
    # "zero123": [d polar, sin d azim, cos d azim, d radius]; "stable": 4th = polar
    zero123_variant: Literal["zero123", "stable"] = "zero123"
    zero123_guidance_scale: float = 3.0
    # the camera Zero123 was trained with; inputs are cropped to it
    zero123_fov_deg: float = bounded(0, 180, default=20.0, above=True)
    text_path: str | None = None  # diffusers layout; None = $DREAMGRASP_TEXT_SD
    text_guidance_scale: float = 10.0
    prompt: str = "an image of a single {label}"
    resolution: int = bounded(8, 4096, default=256)  # novel-view render size fed to the VAE
    elevation_range_deg: list[float] = bounded(-90, 90, default_factory=lambda: [-10.0, 80.0], pair=True)
    t_min: float = bounded(0, 1, default=0.02)
    t_max: float = bounded(0, 1, default=0.98)
    schedule_steps: int = bounded(1, default=1000)  # the deterministic t schedule spans this many calls
    dtype: Literal["float32", "float16", "bfloat16"] = "float32"  # "float16" on a GPU halves memory


@dataclass
class RefineConfig:
    """The instance-wise refinement stage (Section 3.2, Appendix C); iterations 0 = no refinement."""

    HINTS: ClassVar[dict[str, str]] = {"steps": "did you mean 'refine.iterations'?"}

    iterations: int = 0
    render_weight: float = 1000.0  # scene-level RGB render loss
    mask_weight: float = 500.0
    instance_render_weight: float = 1000.0
    guidance_weight: float = 0.1  # lambda_Zero123 (or the built-in prior at scene level)
    instance_guidance_weight_start: float = 0.1  # lambda_instance_SDS for the first `..._switch` iterations
    instance_guidance_weight_end: float = 0.01
    instance_guidance_switch: int = 100
    dbscan_every: int = bounded(1, default=500)
    dbscan_eps: float = bounded(default=0.04, above=True)
    dbscan_min_samples: int = bounded(1, default=1)
    lr_scale: float = 1.0  # learning rates of the coarse stage times this
    background: Literal["random", "black", "white"] = "random"
    plateau_window: int = 0  # as in CoarseConfig: 0 = always run all iterations
    plateau_tolerance: float = 0.01
    plateau_min_iterations: int = 0


@dataclass
class SegmentationConfig:
    """3D instance segmentation (Section 3.2) and cross-view mask matching (Appendix C)."""

    representative_view: int = 0
    similarity_threshold: float = bounded(-1, 1, default=0.9)  # delta
    min_opacity: float = bounded(0, 1, default=0.05)
    match_max_distance: float = 1.0  # ||f_k - f_jl|| above this leaves a mask unmatched


@dataclass
class ExportConfig:
    """TSDF fusion of depth renders from views around each instance."""

    views: int = bounded(1, default=32)
    resolution: int = bounded(8, 4096, default=96)
    voxel_size: float = bounded(default=0.003, above=True)
    truncation: float = bounded(default=0.012, above=True)
    alpha_threshold: float = bounded(0, 1, default=0.5)
    scene_voxel_size: float = bounded(default=0.005, above=True)


@dataclass
class ReconConfig:
    """Everything `recon.reconstruct` needs besides the views."""

    name: str = "custom"
    seed: int = 0
    resolution: int = bounded(16, 4096, default=256)  # long side of the training images (inputs are resized)
    backend: Literal["auto", "cpp", "torch", "gsplat"] = "auto"  # rasterizer: auto, cpp, torch, gsplat
    device: Literal["auto", "cpu", "cuda"] = "auto"  # auto (CUDA when available), cpu, cuda
    # scene-level prior: "none", "builtin" (recon.priors.shelf) or "zero123"
    guidance: Literal["none", "builtin", "zero123"] = "none"
    # refinement prior per instance: "none", "builtin" or "text"
    instance_guidance: Literal["none", "builtin", "text"] = "none"
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    strategy: StrategyConfig = field(default_factory=StrategyConfig)
    coarse: CoarseConfig = field(default_factory=CoarseConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    export: ExportConfig = field(default_factory=ExportConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class ConfigError(KeyError, TypeError, ValueError):
    """A bad config key or value: one line naming the key, what was given and what is allowed.

    A KeyError for an unknown key and a TypeError/ValueError for a bad value, as callers caught before."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else ""


def _show(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"


def _number(value: Any, kind: type, key: str, bounds: tuple) -> int | float:
    """`value` as `kind` (int or float) within `bounds` (a field's range), refusing bools, non-numbers and
    non-finite floats."""
    if isinstance(value, str) and kind is float:
        try:  # PyYAML reads 1e-3 (no dot) as a string
            value = float(value)
        except ValueError:
            pass
    ok = (int,) if kind is int else (int, float)
    if isinstance(value, bool) or not isinstance(value, ok):
        raise ConfigError(f"{key}: expected {'an int' if kind is int else 'a number'}, got {_show(value)}")
    if kind is float:
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
    lo, hi, above = bounds
    if lo is not None and (value <= lo if above else value < lo) or hi is not None and value > hi:
        low = None if lo is None else f"{'>' if above else '>='} {lo}"
        want = " and ".join(part for part in (low, None if hi is None else f"<= {hi}") if part)
        raise ConfigError(f"{key}: {value!r} is out of range (must be {want})")
    return value


def _choice(kind: Any, value: Any, key: str) -> str:
    """A string field's value; for a `Literal[...]` field, one of its strings (with a did-you-mean)."""
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a string, got {_show(value)}")
    choices = typing.get_args(kind) if typing.get_origin(kind) is Literal else ()
    if choices and value not in choices:
        close = difflib.get_close_matches(value, choices, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(choices)}{hint}")
    return value


def check_value(kind: Any, value: Any, key: str, meta: typing.Mapping[str, Any] | None = None) -> Any:
    """`value` checked against the field type `kind` (a `Literal`'s strings, an `X | None`, a list's items) and the
    field's metadata (`bounded`: its range, a [low, high] pair); ConfigError if not."""
    meta = meta or {}
    args = typing.get_args(kind)
    if typing.get_origin(kind) is not Literal and type(None) in args:  # X | None
        if value is None:
            return None
        kind = next(a for a in args if a is not type(None))
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {_show(value)}")
        return value
    if kind in (int, float):
        return _number(value, kind, key, meta.get("range", DEFAULT_RANGE))
    if kind is str or typing.get_origin(kind) is Literal:
        return _choice(kind, value, key)
    if typing.get_origin(kind) is list:
        (item,) = typing.get_args(kind)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {_show(value)}")
        out = [check_value(item, v, key, meta) for v in value]
        if meta.get("pair") and (len(out) != 2 or out[0] > out[1]):
            raise ConfigError(f"{key}: expected [low, high] with low <= high, got {value!r}")
        return out
    return value


def from_dict(cls: type, data: dict[str, Any], where: str = "config") -> Any:
    """Build dataclass `cls` from nested dicts, refusing unknown keys (with a did-you-mean), wrong types and
    out-of-range values; every error is a one-line `ConfigError` naming the dotted key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping, got {_show(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise ConfigError(f"unknown config key {where}.{key}{_did_you_mean(cls, str(key))}")
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.{key} is a section ({kind.__name__}), got {_show(value)}")
            kwargs[key] = from_dict(kind, value, f"{where}.{key}")
        else:
            kwargs[key] = check_value(kind, value, f"{where}.{key}", fields[key].metadata)
    return cls(**kwargs)


def _did_you_mean(cls: type, key: str) -> str:
    """' (did you mean ...?)': a close field of `cls`, else the same name in another section (or at the top)."""
    close = difflib.get_close_matches(key, [f.name for f in dataclasses.fields(cls)], n=1)
    if close:
        return f" (did you mean {close[0]!r}?)"
    hints = typing.get_type_hints(ReconConfig)
    elsewhere = [
        f"{name}.{key}"
        for name, kind in hints.items()
        if dataclasses.is_dataclass(kind) and kind is not cls and key in {f.name for f in dataclasses.fields(kind)}
    ]
    if cls is not ReconConfig and key in hints and not dataclasses.is_dataclass(hints[key]):
        elsewhere.insert(0, key)
    return f" (did you mean {elsewhere[0]!r}?)" if elsewhere else ""


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """`["coarse.iterations=200", "guidance=builtin"]` (the CLI's `--set`) -> nested overrides, checked.

    Values are read as YAML scalars (200 an int, 0.5 a float, true a bool, null None, [0, 60] a list). Each
    key must name a field (did-you-mean otherwise) and each value fit its type and range: a `ConfigError`
    whose message starts with the `--set` item."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {item}: expected KEY=VALUE, e.g. coarse.iterations=200")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as error:
            raise ConfigError(f"--set {item}: the value is not YAML ({str(error).splitlines()[0]})") from None
        cls: type = ReconConfig
        parts = key.split(".")
        node = out
        for depth, part in enumerate(parts):
            fields = {f.name: f for f in dataclasses.fields(cls)}
            where = ".".join(parts[:depth]) or "the config"
            if part not in fields:
                hint = getattr(cls, "HINTS", {}).get(part)
                hint = f" ({hint})" if hint else _did_you_mean(cls, part)
                raise ConfigError(f"--set {item}: {where} has no key {part!r}{hint}")
            kind = typing.get_type_hints(cls)[part]
            last = depth == len(parts) - 1
            if dataclasses.is_dataclass(kind) and not last:
                cls, node = kind, node.setdefault(part, {})
                continue
            if not last:
                raise ConfigError(f"--set {item}: {'.'.join(parts[: depth + 1])} is a value, not a section")
            if dataclasses.is_dataclass(kind):
                raise ConfigError(
                    f"--set {item}: {key} is a section; set one of its keys, e.g. {key}."
                    f"{dataclasses.fields(kind)[0].name}=..."
                )
            try:
                node[part] = check_value(kind, value, key, fields[part].metadata)
            except ConfigError as error:
                raise ConfigError(f"--set {item}: {str(error).removeprefix(key + ': ')}") from None
    return out


def dump_config(config: ReconConfig, path: str | Path) -> Path:
    """Write the resolved config as a YAML preset (loadable by `load_preset(path)`), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    head = f"# The resolved recon config of this run (preset {config.name!r} with every override applied).\n"
    return atomic_write(path, head + yaml.safe_dump(config.to_dict(), sort_keys=False))


def available_presets() -> list[str]:
    """The names of the packaged presets."""
    return sorted(p.name.rsplit(".", 1)[0] for p in preset_dir().iterdir() if p.name.endswith(".yaml"))


def preset_hint(name: str) -> str:
    """' (did you mean ...?)' with the packaged preset closest to `name`, or ''."""
    close = difflib.get_close_matches(name, available_presets(), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _packaged(name: str) -> Traversable:
    """The packaged preset file of a name (it may not exist)."""
    return preset_dir().joinpath(f"{name}.yaml")


def load_preset(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> ReconConfig:
    """A packaged preset by name (recon/presets/<name>.yaml) or a YAML path, with optional nested overrides."""
    path: Traversable = Path(name_or_path)
    if path.suffix not in PRESET_SUFFIXES:
        path = _packaged(str(name_or_path))
    if not path.is_file():
        name = str(name_or_path)
        raise FileNotFoundError(
            f"no recon preset {name!r}{preset_hint(name)}; available: {', '.join(available_presets())}"
        )
    data = _preset_data(path, set())
    stem = path.name.rsplit(".", 1)[0]
    data["name"] = stem if "name" not in (yaml.safe_load(path.read_text()) or {}) else data["name"]
    if overrides:
        data = merge(data, overrides)
    return from_dict(ReconConfig, data, "recon")


def _preset_data(path: Traversable, seen: set[str]) -> dict[str, Any]:
    """A preset's YAML with its `base:` chain (a preset name or a path relative to it) merged underneath."""
    if str(path) in seen:
        raise ValueError(f"recon preset {path} inherits from itself")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise TypeError(f"recon preset {path} must be a mapping")
    base = data.pop("base", None)
    if base is None:
        return data
    if str(base).endswith(PRESET_SUFFIXES):
        base_path: Traversable = Path(base)
        if not base_path.is_absolute() and not base_path.is_file():
            folder = path.parent if isinstance(path, Path) else preset_dir()
            base_path = folder.joinpath(str(base))
    else:
        base_path = _packaged(str(base))
    if not base_path.is_file():
        raise FileNotFoundError(f"recon preset {path.name}: base {base!r} not found")
    parent = _preset_data(base_path, seen | {str(path)})
    parent.pop("name", None)
    return merge(parent, data)


def merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        out[key] = merge(out.get(key, {}), value) if isinstance(value, dict) else value
    return out
