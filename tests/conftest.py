import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")

import pytest  # noqa: E402

import jaxshape  # noqa: E402

# Persistent compilation cache for the suite (issue 18): a second run loads the compiled
# solvers instead of compiling them again. Location: $JAXSHAPE_TEST_CACHE, else
# .pytest_cache/jax-compilation-cache beside this checkout (pytest --cache-clear empties
# it); JAXSHAPE_TEST_CACHE=off runs without one. Subprocess tests get the folder through
# the `jax_cache_env` fixture.
_CACHE_ENV = os.environ.get("JAXSHAPE_TEST_CACHE", "")
_CACHE_DIR: Path | None = None


def pytest_configure(config):
    global _CACHE_DIR
    if _CACHE_ENV.lower() in ("off", "0", "no", "false"):
        return
    if _CACHE_ENV:
        folder = Path(_CACHE_ENV)
    elif getattr(config, "cache", None) is not None:
        folder = config.cache.mkdir("jax-compilation-cache")
    else:  # -p no:cacheprovider
        folder = Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax-compilation-cache"
    _CACHE_DIR = jaxshape.enable_compilation_cache(folder)


@pytest.fixture
def jax_cache_env():
    """Environment for a subprocess that should share the suite's compilation cache
    (the child calls ``jaxshape.enable_compilation_cache()``, which reads JAXSHAPE_CACHE)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if _CACHE_DIR is not None:
        env["JAXSHAPE_CACHE"] = str(_CACHE_DIR)
    return env
