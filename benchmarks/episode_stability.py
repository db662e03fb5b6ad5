"""How stable are the episode tests' outcomes? Each test episode under CPU variants and grasp jitter.

The episode tests assert properties of chaotic simulations (contact, sliding, settling). A property a
test may assert must hold in every run here; one that flips between runs must not be asserted. Each
episode runs in a fresh interpreter per CPU variant (ATEN_CPU_CAPABILITY / OPENBLAS_CORETYPE are read
at start-up), without jitter and with 0.2 mm of seeded noise on each grasp position (a rounding
difference upstream of the motion has the same effect).

    python benchmarks/episode_stability.py --jitters 4
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

VARIANTS = {
    "native": {},
    "avx2-haswell": {"ATEN_CPU_CAPABILITY": "avx2", "OPENBLAS_CORETYPE": "Haswell"},
    "default": {"ATEN_CPU_CAPABILITY": "default"},
}
# (name, env id, objects, seed): the scenes of tests/test_planners.py and tests/test_agents.py
EPISODES = [
    ("retrieval 3 objects seed 0", "DreamGrasp/TargetRetrieval-v1", 3, 0),
    ("declutter 2 objects seed 1", "DreamGrasp/ShelfDeclutter-v1", 2, 1),
]

CHILD = r"""
import json, sys
import numpy as np, gymnasium as gym
import dreamgrasp_env  # noqa: F401
from agents.registry import make_agent
env_id, objects, seed, jitter = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
env = gym.make(env_id, num_objects=objects, object_split="test", image_size=64)
agent = make_agent("oracle", env, seed)
rng = np.random.default_rng(max(jitter, 0))  # jitter -1: none
obs, info = env.reset(seed=seed)
agent.reset(obs, info)
steps, done, step_info, collisions = 0, False, {}, 0
while not done:
    action = dict(agent.act(obs, {**info, **step_info}))
    if jitter >= 0:
        action["grasp"] = action["grasp"].copy()
        action["grasp"][:3] += rng.normal(0.0, 2e-4, 3).astype(np.float32)
    obs, _, terminated, truncated, step_info = env.step(action)
    steps, done = steps + 1, terminated or truncated
    collisions += bool(step_info.get("collision"))
decisions = getattr(agent, "decisions", [])
extra = [getattr(d, "extra", {}) or {} for d in decisions]
print(json.dumps({
    "success": bool(step_info.get("is_success")), "steps": steps, "collisions": collisions,
    "perceptions": getattr(agent, "perceptions", None),
    "unexplained": sum(bool(e.get("perceived")) != bool(e.get("contradiction")) for e in extra[1:]),
}))
"""


def run(env_id: str, objects: int, seed: int, jitter: int, variant: dict[str, str]) -> dict:
    env = {**os.environ, **variant, "OMP_WAIT_POLICY": "PASSIVE"}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, env_id, str(objects), str(seed), str(jitter)],
        capture_output=True,
        text=True,
        env=env,
    )
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"episode_stability: {env_id} seed {seed} jitter {jitter} failed: {last}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jitters", type=int, default=4, help="jittered runs per variant beside the plain one")
    args = parser.parse_args(argv)
    print("| episode | variant | jitter | success | steps | collisions | perceptions | unexplained re-perceptions |")
    print("|---|---|---|---|---|---|---|---|")
    for name, env_id, objects, seed in EPISODES:
        for vname, variant in VARIANTS.items():
            for jitter in [-1, *range(args.jitters)]:
                r = run(env_id, objects, seed, jitter, variant)
                print(
                    f"| {name} | {vname} | {'none' if jitter < 0 else jitter} | {r['success']} | {r['steps']} | "
                    f"{r['collisions']} | {r['perceptions']} | {r['unexplained']} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
