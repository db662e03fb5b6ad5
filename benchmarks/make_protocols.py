"""Write the evaluation protocols' published scene files (agents/evaluation/protocols/<name>.json).

    python benchmarks/make_protocols.py                     # every protocol (dev and evaluation)
    python benchmarks/make_protocols.py --only declutter-4  # one (or several) by name
    python benchmarks/make_protocols.py --check             # compare the files with the env, write nothing

Each protocol's 50 seeds are reset once (about a second each; retrieval scenes take longer, the
sampler rejects scenes whose target is not hidden). Rerun after changing the object library or a
scene sampler: `dreamgrasp eval --protocol` refuses to run on a stale file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.evaluation.protocols import (  # noqa: E402
    PROTOCOLS,
    REGENERATE,
    ProtocolError,
    compare_scene,
    dumps,
    generate,
    load_published,
    make_env,
    published_folder,
)
from agents.evaluation.run_folder import atomic_write  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help=f"protocols to write (known: {', '.join(PROTOCOLS)})")
    parser.add_argument("--out", type=Path, default=None, help="folder (default: the package's protocols/)")
    parser.add_argument("--check", action="store_true", help="compare the published files with the env instead")
    args = parser.parse_args(argv)
    unknown = [n for n in args.only or [] if n not in PROTOCOLS]
    if unknown:
        parser.error(f"--only: unknown protocol {unknown[0]!r}; known: {', '.join(PROTOCOLS)}")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    folder = args.out or published_folder()
    folder.mkdir(parents=True, exist_ok=True)
    chosen = [PROTOCOLS[n] for n in (args.only or PROTOCOLS)]
    # Protocols sharing (env, objects, split) share one env: its construction is the slow part of a first reset.
    groups: dict[tuple, list] = {}
    for p in chosen:
        groups.setdefault((p.env, p.objects, p.split), []).append(p)
    stale, failed, t_all = [], [], time.perf_counter()
    for ps in groups.values():
        env = make_env(ps[0])
        try:
            for p in ps:
                t = time.perf_counter()
                try:
                    record = generate(p, env)
                except ProtocolError as error:  # the others are still written
                    print(f"{error}; {p.name} not written", flush=True)
                    failed.append(p.name)
                    continue
                took = time.perf_counter() - t
                path = folder / f"{p.name}.json"
                if args.check:
                    try:
                        old = load_published(p, folder)
                        diff = next(
                            (
                                d
                                for a, b in zip(old["scenes"], record["scenes"], strict=True)
                                if (d := compare_scene(p, a, b))
                            ),
                            None,
                        )
                    except ProtocolError as error:
                        diff = str(error)
                    print(f"{p.name}: {'stale: ' + diff if diff else 'up to date'} ({took:.0f} s)", flush=True)
                    if diff:
                        stale.append(p.name)
                    continue
                atomic_write(path, dumps(record))
                print(f"{p.name}: {p.describe()} -> {path} ({took:.0f} s)", flush=True)
        finally:
            env.close()
    print(f"{len(chosen)} protocol(s) in {time.perf_counter() - t_all:.0f} s")
    if failed:
        print(f"failed: {', '.join(failed)} (a seed the env cannot reset: a scene sampler bug)")
    if stale:
        print(f"stale: {', '.join(stale)}; regenerate with {REGENERATE} --only {' '.join(stale)}")
    return 1 if stale or failed else 0


if __name__ == "__main__":
    sys.exit(main())
