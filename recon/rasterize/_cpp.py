"""Build (once, cached) and load the C++/OpenMP rasterizer with torch.utils.cpp_extension."""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import time
import warnings
from functools import lru_cache
from pathlib import Path
from types import ModuleType

SOURCE = Path(__file__).parent / "csrc" / "gaussian_raster.cpp"
NAME = "dreamgrasp_gaussian_raster"
log = logging.getLogger(__name__)


def build_directory() -> Path:
    """Where the compiled extension lives: $DREAMGRASP_CACHE/torch_ext/<source hash> or ~/.cache/dreamgrasp/..."""
    root = Path(os.environ.get("DREAMGRASP_CACHE", Path.home() / ".cache" / "dreamgrasp"))
    import torch

    # Built with -march=native: key the cache by the source, torch and this CPU's instruction set.
    key = SOURCE.read_bytes() + torch.__version__.encode() + platform.machine().encode() + _cpu_flags().encode()
    digest = hashlib.sha1(key).hexdigest()[:12]
    return root / "torch_ext" / f"gaussian_raster_{digest}"


def _source_copy(directory: Path) -> Path:
    """The C++ source, copied into its (content-keyed) build directory: ninja rebuilds when a source's path changes,
    so compiling the package's own file made every other checkout or installed copy of the same source (a
    worktree, the wheel test's venv) recompile the shared build, 30-60 s each time it alternated."""
    from recon.files import atomic_write

    copy = directory / SOURCE.name
    data = SOURCE.read_bytes()
    if not copy.is_file() or copy.read_bytes() != data:
        atomic_write(copy, data)
    return copy


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor()


def _summary(error: Exception) -> str:
    """The compiler's error lines (or the message's last line) of a failed build."""
    lines = str(error).splitlines()
    errors = [line.strip() for line in lines if "error" in line.lower() and not line.startswith("RuntimeError")]
    return " | ".join(errors[:3])[:600] or (lines[-1][:600] if lines else repr(error))


@lru_cache(maxsize=1)
def load() -> ModuleType | None:
    """The compiled module, or None (with a warning saying why) when no compiler or build works."""
    try:
        from torch.utils import cpp_extension

        directory = build_directory()
        directory.mkdir(parents=True, exist_ok=True)
        fresh = not (directory / f"{NAME}.so").exists()
        if fresh:  # a first use compiles for 30-60 s: say so, or the first reconstruction looks hung
            log.warning("building the CPU rasterizer (once, 30-60 s; cached in %s)", directory)
        start = time.perf_counter()
        module = cpp_extension.load(
            name=NAME,
            sources=[str(_source_copy(directory))],
            extra_cflags=["-O3", "-fopenmp", "-march=native", "-fno-math-errno", "-fno-trapping-math"],
            extra_ldflags=["-fopenmp"],
            build_directory=str(directory),
            verbose=False,
        )
        if fresh:
            log.warning("built the CPU rasterizer in %.0f s", time.perf_counter() - start)
        return module
    except Exception as error:  # noqa: BLE001 - any build failure means: fall back, and say so
        warnings.warn(
            f"could not build the C++ rasterizer ({type(error).__name__}): {_summary(error)}; "
            "falling back to the slow pure-PyTorch backend",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
