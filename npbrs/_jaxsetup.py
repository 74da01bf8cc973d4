"""Process-wide JAX settings for the command line and the tests: float64 and the persistent compilation
cache (compile time dominates short runs; a warm cache cuts a fresh process's start several-fold)."""

import os
from pathlib import Path

__all__ = ["configure_jax"]


def configure_jax(enable_x64: bool = True, cache_dir: str | None = None) -> None:
    """Turn on float64 and JAX's persistent compilation cache.

    The cache lives in ``$NPBRS_CACHE_DIR`` or ``~/.cache/npbrs/jax`` unless ``cache_dir`` is given.
    """
    import jax

    jax.config.update("jax_enable_x64", enable_x64)
    # arrays a jitted function captures (data-dependent priors, MDP tables) reach XLA as arguments, never
    # as literals, whatever their size: computations of one shape then share one compilation
    jax.config.update("jax_embedded_constants_max_bytes", 0)
    path = Path(cache_dir or os.environ.get("NPBRS_CACHE_DIR") or Path.home() / ".cache" / "npbrs" / "jax")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # an unwritable home only costs compile time
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
