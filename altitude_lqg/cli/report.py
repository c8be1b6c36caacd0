"""`altitude-lqg report`: run what the README's results tables show, write the JSON, regenerate the tables.

    altitude-lqg report [--out docs/results] [--readme README.md] [--size full|ci] [--no-readme]
    altitude-lqg report --check [--out docs/results] [--readme README.md]

Writes OUT.json (every figure, see :mod:`altitude_lqg.cli.report_sections`) and OUT.md (all tables) and replaces
the README's generated blocks (``<!-- results:NAME -->`` ... ``<!-- /results:NAME -->``) with the
render of that JSON. ``--check`` computes nothing: it renders OUT.json and exits 1 with one line per
block when the README differs (or the JSON is not a full-size run). Bad input: one line, exit 2.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only add contention

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from altitude_lqg.cli.report_sections import (
    FIGURE_DIR,
    SECTIONS,
    SIZES,
    compute,
    figure_differences,
    readme_differences,
    render_markdown,
    render_readme,
    update_readme,
)
from altitude_lqg.core.errors import UserError

PROG = "altitude-lqg report"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise UserError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/results", help="path stem of OUT.json and OUT.md (default docs/results)")
    p.add_argument("--readme", default="README.md", help="README whose generated blocks to write or check")
    p.add_argument("--no-readme", action="store_true", help="write OUT.json and OUT.md only")
    p.add_argument("--size", default="full", help="full (the README's runs) or ci (fewer seeds and flights)")
    p.add_argument("--sections", default=",".join(SECTIONS), help="comma-separated subset of " + ", ".join(SECTIONS))
    p.add_argument("--check", action="store_true", help="exit 1 if the README differs from the render of OUT.json")
    return p


def _read(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise UserError(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def _load_json(path: Path) -> dict:
    try:
        data = json.loads(_read(path, "results"))
    except json.JSONDecodeError as exc:
        raise UserError(f"{path} is not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict) or "size" not in data:
        raise UserError(f"{path} is not a results file written by '{PROG}'")
    return data


def check(json_path: Path, readme: Path) -> list[str]:
    """Problems that make the README, the Markdown page or the figures disagree with the results file (empty:
    they agree)."""
    data = _load_json(json_path)
    problems = readme_differences(_read(readme, "README"), render_readme(data))
    md_path = json_path.with_suffix(".md")
    if not md_path.exists() or md_path.read_text() != render_markdown(data):
        problems.append(f"{md_path} differs from the render of the JSON")
    problems += figure_differences(json_path.parent / FIGURE_DIR, data)
    if data["size"].get("name") != "full":
        problems.insert(0, f"{json_path} is a '{data['size'].get('name')}' run; the README shows the full one")
    return problems


def run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    json_path, md_path, readme = out.with_name(out.name + ".json"), out.with_name(out.name + ".md"), Path(args.readme)
    if args.check:
        problems = check(json_path, readme)
        for line in problems:
            print(f"{PROG}: {readme}: {line}", file=sys.stderr)
        if not problems:
            print(f"{readme} agrees with {json_path}")
        return 1 if problems else 0
    if args.size not in SIZES:
        raise UserError(f"--size must be one of {', '.join(SIZES)}, got {args.size!r}")
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown or not sections:
        raise UserError(f"--sections: unknown {', '.join(unknown) or '(none given)'} (one of {', '.join(SECTIONS)})")
    if not args.no_readme:
        text = _read(readme, "README")  # fail before the computation, not after
    old: dict = {}
    if set(sections) != set(SECTIONS) and json_path.exists():
        # a subset: the other sections stay as the results file has them, which needs the same size
        old = _load_json(json_path)
        size = dataclasses.asdict(SIZES[args.size])
        # a size field added since the file was written counts as its default
        if {**size, **old.get("size", {})} != size:
            raise UserError(
                f"{json_path} holds a run of another size ({old.get('size', {}).get('name', '?')}, or other "
                f"settings): run every section, or write elsewhere with --out"
            )
    t0, c0 = time.perf_counter(), time.process_time()
    data = compute(
        args.size,
        sections,
        progress=lambda name: print(f"{PROG}: {name} ...", file=sys.stderr, flush=True),
        figures_dir=json_path.parent / FIGURE_DIR,
    )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    data = {**old, **data}
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
        md_path.write_text(render_markdown(data))
        if not args.no_readme:
            readme.write_text(update_readme(text, render_readme(data)))
    except OSError as exc:
        raise UserError(f"cannot write results: {exc.strerror or exc}") from None
    done = f"wrote {json_path}, {md_path}" + ("" if args.no_readme else f" and the blocks of {readme}")
    print(f"{done} in {wall:.1f} s (cpu {cpu:.1f} s, load average {os.getloadavg()[0]:.1f})")
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        return run(sys.argv[1:] if argv is None else argv)
    except UserError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
