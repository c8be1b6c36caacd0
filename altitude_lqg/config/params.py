"""The node parameters resolved: each is declared once, with its rule, in :mod:`altitude_lqg.core.parameters`;
here its default is read from the core field (:data:`CORE`) and everything follows from the tables: the nodes'
descriptors and ``--help`` text, the run-time refusals, ``config/controller.yaml``, ``config/simulator.yaml`` and
the parameter tables of ``docs/nodes.md`` (``python -m altitude_lqg.config.params --write`` regenerates them,
``--check`` compares).
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import CONTROLLER as CONTROLLER
from altitude_lqg.core.parameters import CORE as CORE
from altitude_lqg.core.parameters import ESTIMATORS as ESTIMATORS
from altitude_lqg.core.parameters import FUSED as FUSED
from altitude_lqg.core.parameters import LTR as LTR
from altitude_lqg.core.parameters import MAX_RATE_MARGIN as MAX_RATE_MARGIN
from altitude_lqg.core.parameters import NODES as NODES
from altitude_lqg.core.parameters import PLANT_NAMES as PLANT_NAMES
from altitude_lqg.core.parameters import SIMULATOR as SIMULATOR
from altitude_lqg.core.parameters import SLAM_MSG_TYPES as SLAM_MSG_TYPES
from altitude_lqg.core.parameters import SOURCE_NAMES as SOURCE_NAMES
from altitude_lqg.core.parameters import Param as Param
from altitude_lqg.core.parameters import check_fields as check_fields
from altitude_lqg.core.parameters import check_frame as check_frame
from altitude_lqg.core.parameters import check_value as check_value
from altitude_lqg.core.parameters import field_rules as field_rules
from altitude_lqg.flight.trajectory import TrajectoryLimits

# the trajectory's defaults that the descriptions quote ({climb_rate_mps:g}, ...)
_TRAJECTORY = TrajectoryLimits()
_TEXT = {k: getattr(_TRAJECTORY, k) for k in ("climb_rate_mps", "cruise_climb_mps", "cruise_descent_mps")}


# -- expansion and defaults -------------------------------------------------------------------


def _core_default(field_name: str, source: str) -> Any:
    """The default of core field ``Class.attr`` (for source ``source`` if the class is per source)."""
    from altitude_lqg.estimators.ltr import EstimatorConfig, default_sources
    from altitude_lqg.plant.sensors import DEFAULT_SENSORS

    cls, attr = field_name.split(".", 1)
    if cls == "EstimatorConfig":
        value = getattr(EstimatorConfig(), attr)
    elif cls == "SourceSettings":
        value = getattr(default_sources()[source], attr)
    elif cls == "SensorSpec":
        value = getattr(DEFAULT_SENSORS[source], attr)
    elif cls in ("ForceModel", "AdaptationSettings", "PositionWeight"):
        from altitude_lqg.estimators.fused import FusedSettings

        settings = FusedSettings()
        if cls == "ForceModel":
            group, name = attr.split(".")
            value = getattr(settings.schedule["precise" if group == "fast" else group], name)
        elif cls == "AdaptationSettings":
            value = getattr(settings.adaptation, attr)
        else:
            value = settings.position_weight[attr]
    elif cls in ("FusedSettings", "TrajectoryLimits", "FlightLimits"):
        from altitude_lqg.estimators.fused import FusedSettings

        settings = FusedSettings()
        holder = {"FusedSettings": settings, "TrajectoryLimits": settings.trajectory, "FlightLimits": settings.flight}
        value = getattr(holder[cls], attr)
        if isinstance(value, dict):
            value = value[source]
    else:
        raise KeyError(f"no core defaults for {field_name}")
    return list(value) if isinstance(value, tuple) else value


@functools.cache
def node_params(node: str) -> tuple[Param, ...]:
    """The parameters of ``node`` ('controller' or 'simulator'), ``{s}`` expanded, defaults resolved."""
    table = NODES[node]
    # the plain parameters in table order, then each source's parameters together (pressure.*, gps.*, ...),
    # a parameter of one source only (gps.velocity_noise_std_mps) with that source's
    def one_source(p: Param) -> str:
        head = p.name.partition(".")[0]
        return head if "{s}" not in p.name and head in SOURCE_NAMES else ""

    pairs = [(p, "") for p in table if "{s}" not in p.name and not one_source(p)]
    pairs += [(p, s) for s in SOURCE_NAMES for p in table if "{s}" in p.name or one_source(p) == s]
    out: list[Param] = []
    for p, s in pairs:
        q = replace(p, name=p.name.format(s=s), description=p.description.format(s=s, **_TEXT), source=s)
        if q.default is CORE:
            q = replace(q, default=_core_default(q.field, s))
        q = replace(q, default=dict(q.source_defaults).get(s, q.default),
                    estimators=dict(q.source_estimators).get(s, q.estimators))
        out.append(q)
    return tuple(out)


def defaults(node: str) -> dict[str, Any]:
    return {p.name: p.default for p in node_params(node)}


def by_name(node: str) -> dict[str, Param]:
    return {p.name: p for p in node_params(node)}


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, (list, tuple)) or type(v).__name__ == "array" else v


def refusal(estimator: str, name: str, value: Any, current: Any) -> str | None:
    """Why setting controller parameter ``name`` from ``current`` to ``value`` at run time is refused under
    ``estimator``: it is read by the other estimator only (an unchanged value is no change); else None."""
    p = by_name("controller").get(name)
    if p is None or estimator in p.estimators or _plain(value) == _plain(current):
        return None
    only = "/".join(p.estimators)
    return (f"{name} is read by the {only} estimator only and this node runs the {estimator} estimator"
            f" (estimator is read-only: start the node with estimator:={only} to use it)")


def unread_settings(estimator: str, values: dict[str, Any]) -> list[str]:
    """The controller parameters in ``values`` that ``estimator`` does not read, set to other than their
    default (the node warns about them at start-up: ``config/controller.yaml`` sets every parameter)."""
    out = []
    for p in node_params("controller"):
        if estimator not in p.estimators and p.name in values and _plain(values[p.name]) != _plain(p.default):
            out.append(p.name)
    return out


def check_node_only(node: str, values: dict[str, Any]) -> None:
    """The rules of the given parameters that no core field checks (choices of a node-only string)."""
    table = by_name(node)
    for name, value in values.items():
        p = table.get(name)
        if p is not None and not p.field:
            check_value(name, value, p)


# -- generated text: help, YAML, docs -----------------------------------------------------------


def _fmt(v: Any) -> str:
    """A value as YAML (and ROS -p) text of the parameter's exact type."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        r = repr(v)
        if "e" in r and "." not in r.split("e")[0]:
            m, e = r.split("e")
            r = f"{m}.0e{e}"  # YAML 1.1 reads 1e-05 as a string
        return r
    return str(v)


def _range_text(p: Param) -> str:
    if p.choices:
        return ", ".join(p.choices)
    if p.lo is None or p.hi is None:
        return ""
    return f"{p.lo:g} .. {p.hi:g}"


def _generic(node: str) -> list[Param]:
    """The parameters with ``{s}`` kept (for the help): one line per template."""
    seen: set[str] = set()
    out = []
    for p in NODES[node]:
        if p.name not in seen:
            seen.add(p.name)
            out.append(p)
    return out


def usage_lines(node: str) -> list[str]:
    """The parameter part of the node's ``--help``."""
    lines = [f"Parameters (<s> = {'|'.join(SOURCE_NAMES)}; docs/nodes.md has defaults and ranges):"]
    if node == "controller":
        lines.append("  (led by 'fused:' or 'ltr:': read by that estimator only; set at run time under the other:"
                     " refused)")
    for p in _generic(node):
        name = p.name.replace("{s}", "<s>")
        extra = [x for x in (_range_text(p), "read-only" if p.read_only else "") if x]
        desc = p.text().replace("{s}", "<s>")
        lines.append(f"  {name}: {desc}" + (f" ({'; '.join(extra)})" if extra else ""))
    return lines


YAML_HEADERS = {
    "controller": (
        "# Defaults of the altitude controller node (`controller`, node altitude_controller); docs/nodes.md\n"
        "# documents each. Use: --ros-args --params-file config/controller.yaml (or the launch file).\n"
        "# Generated from altitude_lqg/config/params.py: python -m altitude_lqg.config.params --write\n"
    ),
    "simulator": (
        "# Defaults of the plant simulator node (`plant_simulator`); docs/nodes.md documents each.\n"
        "# Use: --ros-args --params-file config/simulator.yaml (or the launch file).\n"
        "# Generated from altitude_lqg/config/params.py: python -m altitude_lqg.config.params --write\n"
    ),
}


def render_yaml(node: str) -> str:
    params = node_params(node)
    lines = [YAML_HEADERS[node].rstrip("\n"), "/**:", "  ros__parameters:"]
    groups: dict[str, list[Param]] = {}
    for p in params:
        head, dot, _ = p.name.partition(".")
        groups.setdefault(head if dot else "", []).append(p)

    def line(indent: int, key: str, p: Param) -> str:
        comment = p.text() + (f" ({', '.join(p.choices)})" if p.choices else "")
        return f"{' ' * indent}{key}: {_fmt(p.default)}  # {comment}" + (" [read-only]" if p.read_only else "")

    lines += [line(4, p.name, p) for p in groups.pop("", [])]
    for head, ps in groups.items():
        lines.append(f"    {head}:")
        lines += [line(6, p.name.split(".", 1)[1], p) for p in ps]
    return "\n".join(lines) + "\n"


def _doc_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def render_doc_table(node: str) -> str:
    rows = ["| parameter | default | unit | read-only | range | description |", "|---|---|---|---|---|---|"]
    for p in node_params(node):
        rows.append(
            f"| `{p.name}` | {_doc_value(p.default)} | {p.unit} | {'yes' if p.read_only else ''} | "
            f"{_range_text(p)} | {p.labelled} |"
        )
    return "\n".join(rows) + "\n"


def _markers(node: str) -> tuple[str, str]:
    return (
        f"<!-- BEGIN GENERATED {node} parameters (python -m altitude_lqg.config.params --write) -->\n",
        f"<!-- END GENERATED {node} parameters -->\n",
    )


def render_docs(text: str) -> str:
    """``docs/nodes.md`` text with each generated block replaced by the current table."""
    for node in NODES:
        begin, end = _markers(node)
        i, j = text.find(begin), text.find(end)
        if i < 0 or j < i:
            raise UserError(f"docs/nodes.md has no generated block for the {node} parameters")
        text = text[: i + len(begin)] + render_doc_table(node) + text[j:]
    return text


def generated_files(root: Path) -> dict[Path, str]:
    """Every file generated from the spec, with the text it must have."""
    docs = root / "docs" / "nodes.md"
    return {
        root / "config" / "controller.yaml": render_yaml("controller"),
        root / "config" / "simulator.yaml": render_yaml("simulator"),
        docs: render_docs(docs.read_text()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m altitude_lqg.config.params", description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help="rewrite config/*.yaml and docs/nodes.md's tables")
    ap.add_argument("--check", action="store_true", help="exit 1 if a generated file is out of date")
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[2], help="source tree")
    args = ap.parse_args(argv)
    try:
        files = generated_files(args.root)
    except (OSError, UserError) as err:
        print(f"{ap.prog}: error: {err}", file=sys.stderr)
        return 2
    stale = [path for path, text in files.items() if path.read_text() != text]
    if args.write:
        for path in stale:
            path.write_text(files[path])
            print(f"wrote {path}")
        return 0
    for path in stale:
        print(f"out of date: {path} (python -m altitude_lqg.config.params --write)")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
