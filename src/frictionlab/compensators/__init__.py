"""Compensator kinds: the interface every observer and controller implements, and their registry."""

from .base import CONTROLLER_MEMBERS, OBSERVER_MEMBERS, SIGNAL_NAMES, ControllerKind, ObserverKind
from .registry import (controller_kind, known, observer_kind, register_controller, register_observer)

__all__ = ["CONTROLLER_MEMBERS", "OBSERVER_MEMBERS", "SIGNAL_NAMES", "ControllerKind", "ObserverKind",
           "controller_kind", "known", "observer_kind", "register_controller", "register_observer"]
