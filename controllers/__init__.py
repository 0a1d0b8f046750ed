"""Flight controllers: targets in, rotor thrust commands out (see README.md here)."""

from controllers.cascade import CascadeController, LoopRate
from controllers.gains import GAINS_TOML, ControllerGains, load_gains, save_gains
from controllers.guard import TargetGuard

__all__ = ["CascadeController", "ControllerGains", "GAINS_TOML", "LoopRate", "TargetGuard", "load_gains",
           "save_gains"]
