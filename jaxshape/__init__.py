"""jaxshape: differentiable simulation and gradient-based design of nonlinear mechanical
systems (quay-side container cranes and electrostatic torsional micromirrors) in JAX.

The library never changes global JAX configuration at import. Its solvers need float64
(pull-in voltages and switching times are compared to 5-6 significant digits); enable it
with ``jax.config.update("jax_enable_x64", True)`` before calling them. The ``jaxshape``
command line, the experiments, benchmarks and tests do this themselves.

Compiling the solvers is most of a first call in a new process; the one line
``jaxshape.enable_compilation_cache()`` (opt-in: it changes JAX's configuration) keeps
the compiled programs on disk for later processes.
"""

__version__ = "0.1.0"

from . import numerics as numerics
from . import report as report
from . import mirror as mirror
from . import crane as crane
from ._cache import enable_compilation_cache as enable_compilation_cache
