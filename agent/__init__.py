"""pcn-explorer's learning side: continuous-action Pareto Conditioned Networks.

Importing the package registers the thesis environments with Gymnasium.
"""

from agent import envs as envs  # registers environments

__version__ = "0.1.0"
