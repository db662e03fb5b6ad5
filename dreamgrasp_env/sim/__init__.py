"""The simulation parts (PyBullet client, cameras, the Panda, the shelf, motion).

PyBullet's C code prints `pybullet build time: ...` on file descriptor 2 when it is first imported; in an
eval that is one line per spawned worker, landing inside the progress bar. Every module here imports
pybullet after this package, so it is imported once here with descriptor 2 caught (as `bullet.quiet_c_stdout`
does for descriptor 1), and whatever else was written meanwhile is passed on to stderr.
"""

from __future__ import annotations

import os
import sys
import tempfile

BANNER = b"pybullet build time:"


def _import_pybullet_quietly() -> None:
    if "pybullet" in sys.modules:
        return
    try:
        sys.stderr.flush()
    except (AttributeError, OSError, ValueError):
        pass
    try:
        saved = os.dup(2)
    except OSError:  # no descriptor 2: nothing to keep clean
        import pybullet  # noqa: F401

        return
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            import pybullet  # noqa: F401
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            caught.seek(0)
            rest = b"".join(line for line in caught if not line.startswith(BANNER))
            if rest:
                os.write(2, rest)


_import_pybullet_quietly()
