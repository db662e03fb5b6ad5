"""Target resolution from the two RGB images: how often the env's prompt (point, text) finds the true target.

Over the scenes of the retrieval protocols (default: retrieval-4 and retrieval-6, 50 each), the env resets with
obs_mode="rgb"; the project's RGB segmenter (`ShelfSegmenter` + association, `perceive_views`) segments the
views, and `PointResolver` and `TextResolver` resolve `info["target"]` in the segmenter's ids. Each pick is
scored with the simulator's truth of the same reset (`env.instance_masks()`, never shown to the resolvers):
right when the true instance under most of the picked instance's pixels is the target. The "first instance"
row is what the agents did before prompts: take the segmenter's instance 1 for the target.

Cheap (resets and segmentation only, no reconstruction or planning); run it alone, niced:

    nice -n 10 python benchmarks/target_resolution.py [--protocols retrieval-4 retrieval-6] [--limit N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def truth_of(pick: int | None, masks: np.ndarray, truth: np.ndarray) -> int:
    """The true instance under most of the picked instance's pixels (0: none)."""
    if pick is None:
        return 0
    under = truth[masks == pick]
    under = under[under > 0]
    return int(np.bincount(under).argmax()) if len(under) else 0


def main(argv: list[str] | None = None) -> int:
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.evaluation.protocols import get_protocol
    from agents.perception.segmentation import ShelfSegmenter, perceive_views
    from agents.perception.target import PointResolver, TargetUnresolved, TextResolver, views_from_masks

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocols", nargs="+", default=["retrieval-4", "retrieval-6"])
    ap.add_argument("--limit", type=int, default=None, help="the first N scenes of each protocol")
    ap.add_argument("--image-size", type=int, default=256)
    ap.add_argument("--split", default=None, help="the protocols' seeds drawn from another object split (e.g. hard)")
    args = ap.parse_args(argv)

    segmenter = ShelfSegmenter()
    methods = ("point", "text", "first instance")
    right = {m: 0 for m in methods}
    failures: list[tuple[str, str, int, str, str]] = []
    scenes, t0 = 0, time.perf_counter()
    for name in args.protocols:
        p = get_protocol(name)
        split = args.split or p.split
        env = gym.make(p.env, num_objects=p.objects, object_split=split, obs_mode="rgb", image_size=args.image_size)
        base = env.unwrapped
        for seed in p.seeds[: args.limit]:
            obs, info = env.reset(seed=seed)
            truth = base.instance_masks()
            seen = perceive_views(obs, info, segmenter)
            views = views_from_masks(obs, info, seen.masks)
            views.labels = dict(seen.labels)
            picks: dict[str, int | None] = {"first instance": 1 if 1 in views.ids else None}
            for m, resolver in (("point", PointResolver()), ("text", TextResolver())):
                try:
                    picks[m] = resolver.resolve(info["target"], views)
                except TargetUnresolved as err:
                    picks[m] = None
                    failures.append((name, m, seed, info["target"]["text"], f"unresolved: {err}"))
            scenes += 1
            for m in methods:
                got = truth_of(picks[m], views.masks, truth)
                if got == base.target_id:
                    right[m] += 1
                elif m != "first instance" and picks[m] is not None:
                    what = base.objects[got].label if got else "no object"
                    colours = {i: views.labels.get(i) for i in views.ids}
                    failures.append((name, m, seed, info["target"]["text"], f"picked the {what}; labels {colours}"))
        env.close()
    wall = time.perf_counter() - t0
    where = ", ".join(args.protocols) + (f", split {args.split}" if args.split else "")
    print(f"\n{scenes} scenes of {where} (obs_mode=rgb, {args.image_size} px), {wall:.0f} s\n")
    print("| resolver | scenes | right | accuracy |")
    print("|---|---|---|---|")
    for m in methods:
        print(f"| {m} | {scenes} | {right[m]} | {right[m] / max(scenes, 1):.3f} |")
    if failures:
        print("\nfailures (protocol, resolver, seed, prompt, what happened):")
        for f in failures:
            print("  " + " | ".join(str(x) for x in f))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
