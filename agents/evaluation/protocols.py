"""Named evaluation protocols: a fixed (env, object count, object split, 50 seeds) to report numbers on.

`declutter-2/4/6` and `retrieval-4/6` draw the easy (test) split; `declutter-4-hard` and `retrieval-4-hard` the
hard one. Every protocol has a `-dev` twin.

As Search-for-Grasp publishes 50 initial scenes per object count, each protocol names its 50 seeds
and publishes the scenes they reset to (`protocols/<name>.json` beside this module: per seed, the
object instance behind each id). `dreamgrasp eval --protocol NAME` runs exactly those seeds and
first checks that the env still resets the first of them to the published instances, so a changed
scene sampler cannot silently change the benchmark. Tune on the `-dev` protocols (seeds 0..49),
report on the evaluation ones (seeds 1000..1049). `benchmarks/make_protocols.py` writes the files.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

DECLUTTER = "DreamGrasp/ShelfDeclutter-v1"
RETRIEVAL = "DreamGrasp/TargetRetrieval-v1"
EVAL_SEED0, DEV_SEED0, SCENES = 1000, 0, 50
REGENERATE = "python benchmarks/make_protocols.py"
SCENE_IMAGE_SIZE = 32  # the scene is drawn before anything renders; small images keep the resets cheap


class ProtocolError(ValueError):
    """A protocol's published scenes are missing or no longer what the env resets to."""


@dataclass(frozen=True)
class Protocol:
    """One published scene set: `objects` objects from `split` in `env`, one scene per seed."""

    name: str
    env: str
    objects: int
    split: str
    seeds: tuple[int, ...]

    @property
    def dev(self) -> bool:
        return self.name.endswith("-dev")

    def describe(self) -> str:
        return (
            f"{self.env}, {self.objects} objects, split {self.split}, "
            f"seeds {self.seeds[0]}..{self.seeds[-1]} ({len(self.seeds)} scenes)"
        )


# (task, env, object counts, object split, name tag): the easy split's protocols carry no tag; the hard split's
# (packs, lying bottles, mugs by their handles, prints and varied light: `dreamgrasp_env.envs.hard`) are "-hard".
FAMILIES = (
    ("declutter", DECLUTTER, (2, 4, 6), "test", ""),
    ("retrieval", RETRIEVAL, (4, 6), "test", ""),
    ("declutter", DECLUTTER, (4,), "hard", "-hard"),
    ("retrieval", RETRIEVAL, (4,), "hard", "-hard"),
)


def _protocols() -> dict[str, Protocol]:
    out = {}
    for task, env, counts, split, tag in FAMILIES:
        for n in counts:
            for suffix, seed0 in (("", EVAL_SEED0), ("-dev", DEV_SEED0)):
                name = f"{task}-{n}{tag}{suffix}"
                out[name] = Protocol(name, env, n, split, tuple(range(seed0, seed0 + SCENES)))
    return out


PROTOCOLS: dict[str, Protocol] = _protocols()


def get_protocol(name: str) -> Protocol:
    """The protocol called `name`; ValueError listing the known names otherwise."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; known: {', '.join(PROTOCOLS)}") from None


def published_folder() -> Path:
    """Where the published scene files live (package data)."""
    return Path(str(resources.files("agents.evaluation") / "protocols"))


# ---------------------------------------------------------------------------- scenes
POSITION_TOLERANCE_CM = 0.6  # settled positions are published in cm; a sampler change moves objects by more


def scene_of(seed: int, info: dict, env=None) -> dict:
    """A reset's published record: the seed, the object instance (asset name) behind each id and, given
    the env, each object's settled xy on the board in cm (so a sampler that draws the same instances
    but places them elsewhere is caught too)."""
    scene: dict = {"seed": int(seed), "instances": {str(i): str(n) for i, n in sorted(info["instances"].items())}}
    if "target" in info:
        scene["target"] = int(info["target"]["id"])
    if "hard" in info:  # the hard split's pose per object (upright, lying, a mug's handle turned)
        scene["poses"] = [str(x) for x in info["hard"]["poses"]]
    if env is not None:
        base = env.unwrapped
        c = base.sim.client
        scene["xy_cm"] = {
            str(i): [round(100 * float(v), 1) for v in c.getBasePositionAndOrientation(o.body)[0][:2]]
            for i, o in sorted(base.objects.items())
        }
    return scene


def make_env(p: Protocol):
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401

    return gym.make(p.env, num_objects=p.objects, object_split=p.split, image_size=SCENE_IMAGE_SIZE)


def generate(p: Protocol, env=None, progress=None) -> dict:
    """Reset the env on every seed of `p`: the protocol's published record. `env` may be shared between
    protocols with the same env, object count and split; progress(i, n) is called after each reset."""
    own = env is None
    env = make_env(p) if own else env
    try:
        scenes = []
        for i, seed in enumerate(p.seeds):
            try:
                _, info = env.reset(seed=seed)
            except Exception as error:  # a sampler that cannot draw this seed's scene: name the seed
                raise ProtocolError(
                    f"protocol {p.name}: seed {seed} does not reset ({type(error).__name__}: {error})"
                ) from error
            scenes.append(scene_of(seed, info, env))
            if progress:
                progress(i + 1, len(p.seeds))
    finally:
        if own:
            env.close()
    return {
        "name": p.name,
        "env": p.env,
        "objects": p.objects,
        "split": p.split,
        "seeds": list(p.seeds),
        "scenes": scenes,
    }


def dumps(record: dict) -> str:
    """The published JSON, one scene per line (a regenerated file diffs scene by scene)."""
    head = {k: v for k, v in record.items() if k != "scenes"}
    lines = [f"  {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    scenes = ",\n".join(f"    {json.dumps(s)}" for s in record["scenes"])
    return "{\n" + "\n".join(lines) + '\n  "scenes": [\n' + scenes + "\n  ]\n}\n"


def load_published(p: Protocol, folder: Path | None = None) -> dict:
    """The published record of `p`; ProtocolError when it is missing or was written for other settings."""
    path = (folder or published_folder()) / f"{p.name}.json"
    if not path.is_file():
        raise ProtocolError(
            f"protocol {p.name}: no published scene file {path}; write it with `{REGENERATE} --only {p.name}`"
        )
    record = json.loads(path.read_text())
    want = {"env": p.env, "objects": p.objects, "split": p.split, "seeds": list(p.seeds)}
    differ = [k for k, v in want.items() if record.get(k) != v]
    if differ or len(record.get("scenes", [])) != len(p.seeds):
        what = ", ".join(differ) or "scenes"
        raise ProtocolError(
            f"protocol {p.name}: {path} was written for other settings ({what}); regenerate it "
            f"with `{REGENERATE} --only {p.name}`"
        )
    return record


def compare_scene(p: Protocol, published: dict, actual: dict) -> str | None:
    """None when the env reset `actual` matches the published scene, else what differs (one line)."""
    seed = actual["seed"]
    want, got = published["instances"], actual["instances"]
    if want.keys() != got.keys():
        return f"seed {seed} resets to ids {sorted(got, key=int)}, published {sorted(want, key=int)}"
    for i in sorted(want, key=int):
        if want[i] != got[i]:
            return f"seed {seed} resets object {i} to {got[i]!r}, published {want[i]!r}"
    if "target" in published and published["target"] != actual.get("target"):
        return f"seed {seed} resets the target to {actual.get('target')}, published {published['target']}"
    if "poses" in published and published["poses"] != actual.get("poses"):
        return f"seed {seed} resets the objects' poses to {actual.get('poses')}, published {published['poses']}"
    if "xy_cm" in published and "xy_cm" in actual:  # files written before positions were published have none
        for i in sorted(published["xy_cm"], key=int):
            a, b = published["xy_cm"][i], actual["xy_cm"].get(i)
            if b is None or max(abs(u - v) for u, v in zip(a, b, strict=True)) > POSITION_TOLERANCE_CM:
                return f"seed {seed} puts object {i} at {b} cm, published {a} cm"
    return None


def check_published(p: Protocol, seed: int | None = None, folder: Path | None = None, env=None) -> None:
    """Reset the env on one of the protocol's seeds (its first by default) and raise ProtocolError,
    one line, when the scene is not the published one."""
    record = load_published(p, folder)
    seed = p.seeds[0] if seed is None else seed
    published = next((s for s in record["scenes"] if s["seed"] == seed), None)
    if published is None:
        raise ProtocolError(f"protocol {p.name}: seed {seed} is not one of its scenes")
    own = env is None
    env = make_env(p) if own else env
    try:
        _, info = env.reset(seed=seed)
        actual = scene_of(seed, info, env)
    finally:
        if own:
            env.close()
    diff = compare_scene(p, published, actual)
    if diff:
        raise ProtocolError(
            f"protocol {p.name}: the env's scene sampler changed ({diff}); the published scenes "
            f"are stale: regenerate them with `{REGENERATE} --only {p.name}`"
        )
