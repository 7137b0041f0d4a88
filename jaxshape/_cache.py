"""Opt-in persistent compilation cache: `jaxshape.enable_compilation_cache`.

jaxshape's solvers are large XLA programs; compiling them is most of the first call in
a new process (seconds), while the compiled call takes milliseconds. JAX can keep the
compiled executables on disk and load them in later processes. The library never turns
this on by itself (it changes JAX's global configuration); the ``jaxshape`` command line
and the test suite do, and a library user does it with one line::

    import jaxshape; jaxshape.enable_compilation_cache()
"""

import os
from pathlib import Path

#: Environment variable naming the cache folder (used when ``path`` is not given).
ENV = "JAXSHAPE_CACHE"


def default_cache_dir() -> Path:
    """The cache folder used when none is given: ``$JAXSHAPE_CACHE``, else
    ``~/.cache/jaxshape/jax`` (``$XDG_CACHE_HOME/jaxshape/jax`` when that is set)."""
    env = os.environ.get(ENV)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "jaxshape" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None, *,
                             min_compile_time_secs: float = 0.5) -> Path:
    """Turn on JAX's persistent compilation cache in folder ``path``; returns the folder.

    ``path`` defaults to `default_cache_dir` (``$JAXSHAPE_CACHE`` or
    ``~/.cache/jaxshape/jax``); it is created if missing. Executables whose compilation
    took at least ``min_compile_time_secs`` (seconds) are written there, and every later
    process that compiles the same program (same jaxshape, JAX and XLA flags) loads it
    instead of compiling. This changes JAX's global configuration
    (``jax_compilation_cache_dir`` and ``jax_persistent_cache_min_compile_time_secs``)
    and only when called: importing jaxshape never does. Calling it again with another
    folder switches to that folder.

    The cache is trusted code: do not point it at a folder that others can write to.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    if not (min_compile_time_secs >= 0):
        raise ValueError(
            f"min_compile_time_secs must be >= 0 (seconds), got {min_compile_time_secs!r}")
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    folder = folder.resolve()
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(min_compile_time_secs))
    if previous and previous != str(folder):
        # JAX opens its cache once, on the first compilation; a new folder needs a reset.
        cc.reset_cache()
    return folder
