"""The synthetic scene (a package; the code is in :mod:`.world` for now)."""
from .world import *  # noqa: F401,F403
from .world import __all__  # noqa: F401
