"""planner-svc: optimal navigation plans on maps with uncertain connections (U-graphs).

Importing the package points numba's cache at the user's cache directory
(:func:`planner_svc._jit.configure`), before any of its modules imports numba: compiled kernels
never land inside the installed package or the source tree.
"""

__version__ = "0.1.0"

from planner_svc import _jit

_jit.configure()
