"""The module paths of 0.1.0, kept for one release: ``altitude_lqg.design`` and the like still import, as the
module that now holds the code, with a DeprecationWarning naming the new path (CHANGELOG.rst lists them).

Where a new subpackage took an old module's name (``altitude_lqg.flight``, ``.demo``, ``.px4``,
``.identification``, ``.evaluation``), the
package forwards the old module's names the same way (:func:`forward`).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Callable
from types import ModuleType
from typing import Any

# old module (under altitude_lqg) -> the module that holds its code now
MOVED: dict[str, str] = {
    "errors": "core.errors",
    "yamlio": "core.yamlio",
    "paths": "core.paths",
    "cli_common": "core.cli_common",
    "procs": "core.procs",
    "model": "plant.model",
    "wind": "plant.wind",
    "sensors": "plant.sensors",
    "design": "synthesis.design",
    "gains_io": "synthesis.gains_io",
    "controller": "estimation.digital_controller",
    "estimator_sources": "estimation.source_selection",
    "estimator_failsafe": "estimation.failsafe",
    "estimator_common": "estimation.common",
    "validation": "estimation.validation",
    "innovation_monitor": "estimation.innovation_monitor",
    "disturbance_adaptation": "estimation.disturbance_adaptation",
    "fusion": "estimation.fusion_filter",
    "trajectory": "flight.trajectory",
    "estimator": "estimators.ltr",
    "fused_estimator": "estimators.fused",
    "params": "config.params",
    "robustness": "analysis.robustness",
    "fused_analysis": "analysis.fused_loop",
    "command_quality": "analysis.command_quality",
    "simulation": "sim.closed_loop",
    "vehicle": "sim.vehicle",
    "bags": "identification.bags",
    "px4_link": "px4.link",
    "px4_lockstep": "px4.lockstep",
    "px4_time": "px4.clock",
    "px4_env": "px4.env",
    "px4_logs": "px4.logs",
    "fused_evaluation": "evaluation.fused_loop",
    "fused_gusts": "evaluation.gusts",
    "fused_design": "evaluation.design_search",
    "baseline": "evaluation.baseline",
    "evaluation_figures": "evaluation.figures",
    "design_figures": "evaluation.design_figures",
    "demo_figures": "demo.figures",
    "flight_log": "demo.flight_log",
    "client": "demo.client",
    "design_cli": "cli.design",
    "evaluation_cli": "cli.evaluate",
    "identification_cli": "cli.identify",
    "report_cli": "cli.report",
    "report": "cli.report_sections",
}
# old modules whose name a subpackage took -> the module its names are forwarded to
FORWARDED: dict[str, str] = {
    "evaluation": "evaluation.ltr_loop",
    "identification": "identification.identify",
    "demo": "demo.run",
    "flight": "flight.controller",
    "px4": "px4.bridge",
}


def _warn(old: str, new: str) -> None:
    warnings.warn(
        f"{old} is deprecated since 0.2.0 and goes in the next release: use {new}", DeprecationWarning, stacklevel=3
    )


class _MovedLoader(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        _warn(module.__name__, self.new)
        # the import system returns what sys.modules holds under the old name: the new module itself
        sys.modules[module.__name__] = importlib.import_module(self.new)


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        head, _, old = fullname.partition(".")
        if head != "altitude_lqg" or old not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, _MovedLoader(f"altitude_lqg.{MOVED[old]}"))


def install() -> None:
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())


def forward(package: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package`` (``altitude_lqg.flight``): a submodule is imported as usual, any
    other name is looked up in the old module's new home, with the warning."""
    old = package.partition(".")[2]
    new = f"altitude_lqg.{FORWARDED[old]}"

    def __getattr__(name: str) -> Any:
        if name.startswith("__") or importlib.util.find_spec(f"{package}.{name}") is not None:
            raise AttributeError(name)  # a submodule not imported yet: the import system takes it from here
        target = importlib.import_module(new)
        if not hasattr(target, name):
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        _warn(f"{package}.{name}", f"{new}.{name}")
        return getattr(target, name)

    return __getattr__
