"""`make results`: re-run the commands behind every results table of the docs and rewrite them.

A results table lives in README.md or docs/*.md between two markers, each on a line of its own:

    <!-- results: manipulation -->
    | ... the table ... |

    Produced by `assay run ...` (`make results`) on <machine>, <date>, commit <hash>.
    <!-- /results: manipulation -->

`TABLES` says, for each table, the files it appears in, the `assay` commands that produce its
numbers (each writes into its own directory, `runs/results/TABLE/LABEL/`) and the function that
renders those directories' JSON files into the table. `python -m benchmarks.results` runs the
commands, renders each table and replaces what is between its markers; everything outside the
markers is left byte for byte as it was.

Long work never loses what it has done. Each run directory gets a stamp, `results-stamp.json`,
with the command, the commit (and a digest of uncommitted changes to the code) and the files it
read, written before the command starts and again when it has finished. A directory whose stamp
says it finished the same command at the same commit is reused; one that started the same command
at the same commit is resumed (the `assay` commands resume from their own saved files); anything
else in it is cleared and the command runs afresh.

    python -m benchmarks.results                      # every table (the battery takes 40 min)
    python -m benchmarks.results --only agv agv-ablation
    python -m benchmarks.results --list               # the tables, their commands, their runs
    python -m benchmarks.results --check              # render from the runs there; run nothing
    python -m benchmarks.results --render --only agv  # the same, and rewrite the table

`--check` exits with status 1 when a table would change or has no finished runs to render from,
so it is what a check in CI runs after `make results`. Bad markers or names exit with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import hashlib
import itertools
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from assay._io import atomic_write_bytes, atomic_write_json

ROOT = Path(__file__).resolve().parent.parent
"""The repository: its README.md and docs/, and `runs/results/` where the runs go."""
RESULTS = Path("runs") / "results"
"""Where each table's runs go (relative to the repository): `RESULTS/TABLE/LABEL/`."""
STAMP = "results-stamp.json"
"""The file in each run directory that says which command, at which commit, made it."""
CODE = ("src", "pyproject.toml")
"""The paths whose uncommitted changes can change what a command computes."""
_INPUT_OPTIONS = ("--design", "--config")
"""Options whose value is a file a command reads: its digest is part of the run's identity."""

_OPEN = re.compile(r"<!-- results: (?P<name>[A-Za-z0-9_.-]+) -->")
_CLOSE = re.compile(r"<!-- /results: (?P<name>[A-Za-z0-9_.-]+) -->")
_FENCE = re.compile(r"^ {0,3}(```|~~~)")


class ResultsError(ValueError):
    """A marker, table name or run that `make results` cannot work with; the message says where
    and what to do."""


@dataclasses.dataclass(frozen=True)
class Command:
    """One `assay` command behind a table.

    Attributes:
        label: the run directory's name, `runs/results/TABLE/LABEL/`.
        args: the arguments after `assay`; `{out}` is the run directory and `{table}` the
            table's directory (`runs/results/TABLE`), both relative to the repository.
        done: the files a finished run has in its directory (what the renderer reads).
    """

    label: str
    args: tuple[str, ...]
    done: tuple[str, ...]

    def argv(self, table: str) -> list[str]:
        """The arguments with the directories filled in.

        Example:
            >>> Command("toy", ("ablate", "toy", "--out", "{out}"), ("ablation.json",)).argv("t")
            ['ablate', 'toy', '--out', 'runs/results/t/toy']
        """
        places = {"out": str(RESULTS / table / self.label), "table": str(RESULTS / table)}
        return [arg.format(**places) for arg in self.args]


Renderer = Callable[[Mapping[str, Path]], str]
"""Renders a table (Markdown, no trailing newline) from its run directories, by label."""


@dataclasses.dataclass(frozen=True)
class Table:
    """A results table: where it appears, what produces it, how it is rendered.

    Attributes:
        name: the name in its markers, `<!-- results: NAME -->`.
        files: the files (relative to the repository) that carry its markers.
        commands: the commands that produce its numbers, run in this order.
        render: the table's Markdown from the run directories, by command label.
    """

    name: str
    files: tuple[str, ...]
    commands: tuple[Command, ...]
    render: Renderer


# --- markers ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Region:
    """The lines between a table's markers in a file (line numbers from 1, markers excluded).

    Attributes:
        name: the table's name.
        path: the file, as it is named in messages.
        open: the line of `<!-- results: NAME -->`.
        close: the line of `<!-- /results: NAME -->`.
    """

    name: str
    path: str
    open: int
    close: int


def find_regions(text: str, path: str) -> list[Region]:
    """The results regions of a Markdown text, in order; markers inside code fences are text.

    Raises:
        ResultsError: a marker without its partner, or a region inside another; the message names
            the file and the line.

    Example:
        >>> text = "intro\\n<!-- results: toy -->\\n| a |\\n<!-- /results: toy -->\\n"
        >>> find_regions(text, "README.md")
        [Region(name='toy', path='README.md', open=2, close=4)]
        >>> find_regions("<!-- /results: toy -->\\n", "README.md")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        benchmarks.results.ResultsError: README.md:1: `<!-- /results: toy -->` closes a table ...
    """
    regions = []
    opened: tuple[str, int] | None = None
    fenced = False
    for number, line in enumerate(text.splitlines(), start=1):
        if _FENCE.match(line):
            fenced = not fenced
        if fenced:
            continue
        start, end = _OPEN.fullmatch(line.strip()), _CLOSE.fullmatch(line.strip())
        if start:
            if opened is not None:
                raise ResultsError(
                    f"{path}:{number}: `{line.strip()}` opens a table inside `{opened[0]}` "
                    f"(opened on line {opened[1]}); close that one first with "
                    f"`<!-- /results: {opened[0]} -->`"
                )
            opened = (start["name"], number)
        elif end:
            if opened is None or opened[0] != end["name"]:
                raise ResultsError(
                    f"{path}:{number}: `{line.strip()}` closes a table that no "
                    f"`<!-- results: {end['name']} -->` above it opens"
                    + (f" (`{opened[0]}` is open since line {opened[1]})" if opened else "")
                )
            regions.append(Region(opened[0], path, opened[1], number))
            opened = None
    if opened is not None:
        raise ResultsError(
            f"{path}:{opened[1]}: `<!-- results: {opened[0]} -->` is never closed; add "
            f"`<!-- /results: {opened[0]} -->` after the table's last line"
        )
    return regions


def replace_regions(text: str, path: str, contents: Mapping[str, str]) -> str:
    """`text` with what is between the markers of each table in `contents` replaced by it.

    Everything else, the markers included, is kept byte for byte (line endings too).

    Example:
        >>> text = "a\\n<!-- results: toy -->\\nold\\n<!-- /results: toy -->\\nb\\n"
        >>> print(replace_regions(text, "README.md", {"toy": "| new |"}), end="")
        a
        <!-- results: toy -->
        | new |
        <!-- /results: toy -->
        b
    """
    lines = text.splitlines(keepends=True)
    for region in reversed(find_regions(text, path)):
        if region.name not in contents:
            continue
        marker = lines[region.open - 1]
        ending = marker[len(marker.rstrip("\r\n")) :] or "\n"
        body = [line + ending for line in contents[region.name].split("\n")]
        lines[region.open : region.close - 1] = body
    return "".join(lines)


def region_text(text: str, region: Region) -> str:
    """What is between a region's markers now, as `replace_regions` would write it."""
    lines = text.splitlines()[region.open : region.close - 1]
    return "\n".join(lines)


def documents(root: Path) -> list[Path]:
    """The files whose results tables `make results` keeps: README.md and docs/*.md."""
    found = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    return [path for path in found if path.is_file()]


def scan(root: Path, tables: Sequence[Table]) -> dict[str, list[Region]]:
    """Every table's regions in the documents, checked against the registry.

    Raises:
        ResultsError: a bad marker (see `find_regions`), a name that is not a registered table
            or in a file the table is not registered for, or a registered table whose markers
            are missing from one of its files.
    """
    known = {table.name: table for table in tables}
    found: dict[str, list[Region]] = {name: [] for name in known}
    for path in documents(root):
        name = path.relative_to(root).as_posix()
        for region in find_regions(path.read_text(encoding="utf-8"), name):
            table = known.get(region.name)
            if table is None:
                raise ResultsError(
                    f"{name}:{region.open}: no results table is called {region.name!r}; "
                    f"the tables are {sorted(known)} (benchmarks/results.py, TABLES)"
                )
            if name not in table.files:
                raise ResultsError(
                    f"{name}:{region.open}: table {region.name!r} is registered for "
                    f"{list(table.files)}, not {name}; add the file to its `files` in "
                    "benchmarks/results.py or remove the markers"
                )
            found[region.name].append(region)
    for table in tables:
        for file in table.files:
            if not any(region.path == file for region in found[table.name]):
                raise ResultsError(
                    f"{file}:1: table {table.name!r} is registered for this file, but no "
                    f"`<!-- results: {table.name} -->` ... `<!-- /results: {table.name} -->` "
                    "is in it; put the markers around the table"
                )
    return found


# --- runs ---------------------------------------------------------------------------------------


def _git(*args: str) -> str:
    try:
        done = subprocess.run(
            ["git", "--no-optional-locks", *args],
            cwd=ROOT,
            capture_output=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError) as error:
        detail = getattr(error, "stderr", b"") or str(error).encode()
        raise ResultsError(
            f"cannot tell which commit the runs are made at: `git {' '.join(args)}` in {ROOT} "
            f"failed ({detail.decode(errors='replace').strip()}); run make results in a git "
            "checkout of assay"
        ) from None
    return done.stdout.decode()


def code_identity() -> dict[str, str | None]:
    """The code a run is made with: the commit and a digest of uncommitted changes to `CODE`.

    `changes` is None when `src/` and pyproject.toml are as committed.

    Example:
        >>> sorted(code_identity())
        ['changes', 'commit']
    """
    commit = _git("rev-parse", "HEAD").strip()
    diff = _git("diff", "HEAD", "--binary", "--", *CODE)
    untracked = _git("ls-files", "--others", "--exclude-standard", "--", *CODE).split()
    digest = hashlib.sha256(diff.encode())
    for name in sorted(untracked):
        digest.update(name.encode() + b"\0" + (ROOT / name).read_bytes())
    changes = digest.hexdigest() if diff or untracked else None
    return {"commit": commit, "changes": changes}


def machine() -> str:
    """The CPU model and its number of cores, as the tables state it.

    Example:
        >>> machine().endswith(" cores") or machine().endswith(" core")
        True
    """
    model = ""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                model = line.partition(":")[2].strip()
                break
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    cores = os.cpu_count() or 1
    return f"{model}, {cores} {'core' if cores == 1 else 'cores'}"


def _say(text: str) -> None:
    """Progress, between the commands' own output."""
    print(text, flush=True)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _identity(argv: Sequence[str], code: Mapping[str, Any], root: Path) -> dict[str, Any]:
    """What must match for a run directory to be reused: command, code and the files it reads."""
    inputs = {}
    for option, value in itertools.pairwise(argv):
        if option in _INPUT_OPTIONS:
            path = root / value
            inputs[value] = _digest(path) if path.is_file() else None
    return {"command": list(argv), **code, "inputs": inputs}


def read_stamp(out: Path) -> dict[str, Any] | None:
    """A run directory's stamp, or None when it has none (or one that cannot be read)."""
    try:
        stamp = json.loads((out / STAMP).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return stamp if isinstance(stamp, dict) else None


def _same(stamp: Mapping[str, Any], identity: Mapping[str, Any]) -> bool:
    return all(stamp.get(key) == value for key, value in identity.items())


def finished(out: Path, command: Command) -> bool:
    """Whether a run directory holds a finished run: a stamp that says so and the files."""
    stamp = read_stamp(out)
    return (
        stamp is not None
        and "finished" in stamp
        and all((out / name).is_file() for name in command.done)
    )


Execute = Callable[[Sequence[str], Path], int]
"""Runs `assay ARGS` in a folder and returns its exit status."""


def run_assay(args: Sequence[str], cwd: Path) -> int:
    """Run `assay ARGS` with this Python, its output on this terminal; its exit status.

    On Ctrl-C the command (which got it too) is waited for while it saves what it did.
    """
    process = subprocess.Popen([sys.executable, "-m", "assay.cli", *args], cwd=cwd)
    try:
        return process.wait()
    except KeyboardInterrupt:
        process.wait()
        raise


def ensure(
    table: Table,
    command: Command,
    code: Mapping[str, Any],
    root: Path,
    execute: Execute = run_assay,
) -> Path:
    """The command's finished run directory: reused, resumed or made afresh (see the module).

    Raises:
        ResultsError: the command failed, or finished without the files its table needs.
    """
    argv = command.argv(table.name)
    out = root / RESULTS / table.name / command.label
    shown = f"`assay {shlex.join(argv)}`"
    identity = _identity(argv, code, root)
    stamp = read_stamp(out)
    same = stamp is not None and _same(stamp, identity)
    where = out.relative_to(root)
    if same and finished(out, command):
        _say(f"{table.name}: reusing {where}, finished {(stamp or {}).get('finished')}")
        return out
    if out.exists() and not same:
        why = "made by another command or code" if stamp else "not made by make results"
        _say(f"{table.name}: clearing {where} ({why})")
        shutil.rmtree(out)
    started = time.perf_counter()
    record = {**identity, "machine": machine(), "started": _now(), "resumed": same}
    atomic_write_json(out / STAMP, record)
    _say(f"{table.name}: {shown}" + (" (resuming)" if same else ""))
    status = execute(argv, root)
    if status == 130:
        raise KeyboardInterrupt
    if status != 0:
        raise ResultsError(
            f"{shown} failed with exit status {status} (its output is above); what it did is "
            f"kept in {out.relative_to(root)}, and the same command resumes it"
        )
    missing = [name for name in command.done if not (out / name).is_file()]
    if missing:
        raise ResultsError(
            f"{shown} finished but wrote no {missing} in {out.relative_to(root)}; the table "
            f"{table.name!r} is rendered from them (benchmarks/results.py, TABLES)"
        )
    record.update(finished=_now(), seconds=time.perf_counter() - started)
    atomic_write_json(out / STAMP, record)
    return out


# --- rendering ----------------------------------------------------------------------------------


def _join(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def footer(table: Table, runs: Mapping[str, Path]) -> str:
    """The line under a table: its commands, and the machine, date and commit of their runs.

    Example:
        >>> stamp = {"machine": "Some CPU, 2 cores", "finished": "2026-12-16T10:00:00Z",
        ...          "commit": "a87d74f0123", "changes": None}
        >>> atomic_write_json(tmp_path / STAMP, stamp)
        >>> toy = Table("toy", ("README.md",), (Command("a", ("ablate", "toy"), ()),), str)
        >>> footer(toy, {"a": tmp_path})  # doctest: +ELLIPSIS
        'Produced by `assay ablate toy` (`make results`) on Some CPU, 2 cores, 2026-12-16, ...'
    """
    stamps = [read_stamp(runs[command.label]) or {} for command in table.commands]
    commands = [f"`assay {shlex.join(command.argv(table.name))}`" for command in table.commands]
    machines = list(
        dict.fromkeys(str(stamp.get("machine", "an unknown machine")) for stamp in stamps)
    )
    dates = sorted({str(stamp.get("finished", "an unknown date"))[:10] for stamp in stamps})
    date = dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}"
    commits = []
    for stamp in stamps:
        commit = str(stamp.get("commit", "unknown"))[:7]
        if stamp.get("changes"):
            commit += " with uncommitted changes to src/"
        commits.append(commit)
    commits = list(dict.fromkeys(commits))
    return (
        f"Produced by {_join(commands)} (`make results`) on {'; '.join(machines)}, {date}, "
        f"{'commit' if len(commits) == 1 else 'commits'} {_join(commits)}."
    )


def render(table: Table, runs: Mapping[str, Path]) -> str:
    """What goes between a table's markers: the table, a blank line and its footer."""
    return f"{table.render(runs)}\n\n{footer(table, runs)}"


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ResultsError(f"cannot read {path} ({error}); run make results again") from None


def _get(record: Any, path: Path, *keys: str) -> Any:
    """`record[k1][k2]...`, or an error that names the file and the missing field."""
    value = record
    for key in keys:
        if not isinstance(value, Mapping) or key not in value:
            raise ResultsError(
                f"{path} has no {'.'.join(keys)}: it was not written by the assay command the "
                "table's renderer expects (benchmarks/results.py)"
            )
        value = value[key]
    return value


def digits(value: float | None, significant: int = 3) -> str:
    """A number to `significant` digits, trailing zeros kept; None is "no bound".

    Example:
        >>> digits(2.5), digits(0.0409123), digits(1234.0), digits(None)
        ('2.50', '0.0409', '1234', 'no bound')
    """
    if value is None:
        return "no bound"
    if abs(value) >= 10 ** (significant - 1):
        return f"{value:.0f}"
    return f"{value:#.{significant}g}".rstrip(".")


def duration(seconds: float) -> str:
    """A wall time as the tables write it.

    Example:
        >>> duration(23.04), duration(290.2), duration(2472.0), duration(7380.0)
        ('23.0 s', '4 min 50 s', '41 min 12 s', '2 h 3 min')
    """
    if round(seconds, 1) < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {rest} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes} min"


def markdown(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown table.

    Example:
        >>> print(markdown(["", "a"], [["x", "1"]]))
        | | a |
        |---|---|
        | x | 1 |
    """

    def line(cells: Sequence[str]) -> str:
        return "|" + "|".join(f" {cell} " if cell else " " for cell in cells) + "|"

    return "\n".join([line(header), "|" + "---|" * len(header), *(line(row) for row in rows)])


def _summary(out: Path) -> dict[str, Any]:
    return _read(out / "summary.json")


def _wall_time(out: Path) -> str:
    """The command's wall time from its stamp (unknown when it was resumed)."""
    stamp = read_stamp(out) or {}
    if stamp.get("resumed") or "seconds" not in stamp:
        return "unknown (resumed)"
    return duration(float(stamp["seconds"]))


def _sensitivity(path: Path) -> str:
    """A sensitivity certificate's stated bound, and its fitted end point when ξ < 0 credibly,
    with the pair that refuted it where the run's challenge found one."""
    certificate = _read(path)
    text = digits(_get(certificate, path, "bound"))
    credible = _get(certificate, path, "prob_bounded") >= _get(certificate, path, "confidence")
    endpoint = certificate.get("endpoint_bound")
    if credible and endpoint is not None:
        challenge = certificate.get("challenge") or {}
        if challenge.get("refuted"):
            outcome = f"refuted by a pair at {digits(challenge['worst'])}"
        else:
            outcome = "a model extrapolation"
        text += f" (ξ < 0 credibly; fitted end point {digits(endpoint)}, {outcome})"
    return text


PAPER_AGV = {
    "mean": "3.94 -> 3.145",
    "variance": "-> 0.116",
    "initial": "1.77 m",
    "optimized": "0.209 m",
    "improvement": "8.4x",
    "optimize": "214 s here (3 min 34 s on 8 cores)",
    "certify": "",
}
"""The original column of the AGV table: the paper authors' logged run (their code's time on this
project's machine). No assay command produces these; they are quoted, not measured."""


def render_agv(runs: Mapping[str, Path]) -> str:
    """The case-1 table: `assay run agv --variant paper` and `assay run agv`, beside the paper."""
    columns = [PAPER_AGV]
    for label in ("paper", "corrected"):
        path = runs[label] / "summary.json"
        summary = _summary(runs[label])
        initial, optimized = _get(summary, path, "initial"), _get(summary, path, "optimized")
        improvement = summary.get("improvement")
        columns.append(
            {
                "mean": f"{initial['mean']:.3f} -> {optimized['mean']:.3f}",
                "variance": f"{initial['variance']:.3f} -> {optimized['variance']:.3f}",
                "initial": f"{digits(initial['bound'])} m",
                "optimized": f"{digits(optimized['bound'])} m",
                "improvement": "n/a" if improvement is None else f"{improvement:.1f}x",
                "optimize": duration(_get(summary, path, "timings", "optimize")),
                "certify": duration(_get(summary, path, "timings", "certify")),
            }
        )
    rows = [
        ("mean cost, initial -> optimized", "mean"),
        ("variance of the cost, initial -> optimized", "variance"),
        ("97% bound on max estimation error, initial", "initial"),
        ("97% bound on max estimation error, optimized", "optimized"),
        ("improvement (initial bound / optimized bound)", "improvement"),
        ("optimization time, compilation included", "optimize"),
        ("certification of both designs (2 x 1.2 million runs)", "certify"),
    ]
    header = ["", "original (paper)", "assay, `paper` variant", "assay, `corrected` variant"]
    return markdown(header, [[text, *(c[key] for c in columns)] for text, key in rows])


PAPER_MANIPULATION = {
    "mean": "0.1635 -> 0.0964",
    "variance": "0.128 -> 0.0285",
    "bound": "",
    "sensitivity": '0.63 "m per unit friction"',
    "position": "",
    "optimize": "45 min 32 s on 8 cores",
    "whole": "",
}
"""The original column of the box-pushing table: the paper's figures, quoted, not measured."""


def render_manipulation(runs: Mapping[str, Path]) -> str:
    """The case-2 table: the three `assay run manipulation` runs and the position sensitivity."""
    columns = [PAPER_MANIPULATION]
    for label in ("paper", "network-key-18", "corrected"):
        out = runs[label]
        path = out / "summary.json"
        summary = _summary(out)
        initial, optimized = _get(summary, path, "initial"), _get(summary, path, "optimized")
        optimization = _get(summary, path, "optimization")
        position = runs["paper-position"] / "certificate-sensitivity.json"
        columns.append(
            {
                "mean": f"{digits(initial['mean'])} -> {digits(optimized['mean'])}",
                "variance": f"{digits(initial['variance'])} -> {digits(optimized['variance'])}",
                "bound": f"{digits(initial['bound'])} -> {digits(optimized['bound'])}",
                "sensitivity": _sensitivity(out / "certificate-sensitivity.json"),
                "position": _sensitivity(position) if label == "paper" else "",
                "optimize": f"{duration(_get(summary, path, 'timings', 'optimize'))} "
                f"({optimization['status']}, {optimization['iterations']} iterations)",
                "whole": _wall_time(out),
            }
        )
    rows = [
        ("mean squared error, initial -> optimized", "mean"),
        ("variance, initial -> optimized", "variance"),
        (
            "97% bound on the squared error of the worst of 1,000 pushes, initial -> optimized",
            "bound",
        ),
        (
            "friction sensitivity of the optimized design, 97% bound (cost per unit friction)",
            "sensitivity",
        ),
        ("the same for the final position error (m per unit friction), 300 blocks", "position"),
        ("optimization, compilation included", "optimize"),
        ("whole run (certify both designs, sensitivity)", "whole"),
    ]
    header = [
        "",
        "original (paper)",
        "assay, `paper` variant",
        "`paper` variant, `network_key=18`",
        "assay, `corrected` variant",
    ]
    return markdown(header, [[text, *(c[key] for c in columns)] for text, key in rows])


def ablation_renderer(mean: str, number: Callable[[float], str], details: bool) -> Renderer:
    """A renderer of `assay ablate`'s `ablation.json` (run label `ablation`), one row a run.

    Args:
        mean: the mean column's header ("mean cost").
        number: how the mean and the variance are written.
        details: whether the evaluations cell adds the iterations and the status.

    Example:
        >>> out = tmp_path / "ablation"
        >>> row = {"run": "AD, λ = 0.1", "mean": 3.0782, "variance": 0.0953,
        ...        "wall_time": 23.5, "evaluations": 116, "iterations": 18, "status": "stalled"}
        >>> atomic_write_json(out / "ablation.json", {"config": "", "rows": [row]})
        >>> print(ablation_renderer("mean cost", "{:.3f}".format, True)({"ablation": out}))
        | run | mean cost | variance | wall time | evaluations |
        |---|---|---|---|---|
        | AD, λ = 0.1 | 3.078 | 0.095 | 23.5 s | 116 (18 iterations, stalled) |
    """

    def render_ablation(runs: Mapping[str, Path]) -> str:
        path = runs["ablation"] / "ablation.json"
        rows = []
        for row in _get(_read(path), path, "rows"):
            evaluations = str(row["evaluations"])
            if details:
                evaluations += f" ({row['iterations']} iterations, {row['status']})"
            rows.append(
                [
                    row["run"],
                    number(row["mean"]),
                    number(row["variance"]),
                    duration(row["wall_time"]),
                    evaluations,
                ]
            )
        return markdown(["run", mean, "variance", "wall time", "evaluations"], rows)

    return render_ablation


def battery_renderer(label: str) -> Callable[[Mapping[str, Path]], str]:
    """A coverage battery's table, as `assay coverage --battery NAME` prints it."""

    def render_battery(runs: Mapping[str, Path]) -> str:
        from assay.certify.coverage import BatteryCell
        from assay.cli import battery_table

        path = runs[label] / "battery.json"
        cells = _get(_read(path), path, "cells")
        return battery_table({name: BatteryCell.from_dict(cell) for name, cell in cells.items()})

    return render_battery


def _run(label: str, *args: str, done: tuple[str, ...] = ("summary.json",)) -> Command:
    return Command(label, (*args, "--out", "{out}"), done)


_RUN_FILES = ("summary.json", "certificate-initial.json", "certificate-optimized.json")

TAIL_SAMPLES = 1024
"""The sample set of the tail-objective tables: a CVaR at 0.99 averages its worst 10.24 runs."""


def tail_objectives(
    name: str,
    files: tuple[str, ...],
    case: tuple[str, ...],
    metric: str,
    objectives: Mapping[str, str],
) -> Table:
    """A table of optimizations of one case under several risks, each certified afresh.

    Each objective's risk also carries the term `0*cvar(0.99, METRIC)` (weight 0: reported,
    not minimized), so that every row has the CVaR at 0.99 of the certified metric on the
    sample set and on the held-out set of the same size. Every design (the initial one and each
    optimum) gets a certificate of 300 blocks of 1,000 runs plus 100 held out.
    """
    watched = "cvar(0.99)" if metric == "cost" else f"cvar(0.99, {metric})"
    certify = ("--blocks", "300", "--holdout", "100")
    commands = [_run("initial", "certify", *case, *certify, done=("certificate-worst-case.json",))]
    for label, risk in objectives.items():
        full = f"{risk} + 0*{watched}" if watched not in risk else risk
        commands.append(
            _run(
                label,
                *("optimize", *case, "--samples", str(TAIL_SAMPLES), "--risk", full),
                done=("optimize.json", "design.json"),
            )
        )
        commands.append(
            _run(
                f"{label}-certificate",
                *("certify", *case, "--design", f"{{table}}/{label}/design.json", *certify),
                done=("certificate-worst-case.json",),
            )
        )

    def render(runs: Mapping[str, Path]) -> str:
        first = runs[next(iter(objectives))] / "optimize.json"
        initial = _get(_read(first), first, "initial")
        held = _get(_read(first), first, "held_out", "initial")
        bound = _read(runs["initial"] / "certificate-worst-case.json").get("bound")
        rows = [
            [
                "initial design",
                digits(initial["mean"]),
                digits(initial["variance"]),
                f"{digits(initial['terms'][watched])} / {digits(held[watched])}",
                digits(bound),
                "",
            ]
        ]
        for label, risk in objectives.items():
            path = runs[label] / "optimize.json"
            record = _read(path)
            optimized = _get(record, path, "optimized")
            held_out = _get(record, path, "held_out", "optimized")
            certificate = _read(runs[f"{label}-certificate"] / "certificate-worst-case.json")
            status = _get(record, path, "status")
            rows.append(
                [
                    f"`{risk}`",
                    digits(optimized["mean"]),
                    digits(optimized["variance"]),
                    f"{digits(optimized['terms'][watched])} / {digits(held_out[watched])}",
                    digits(certificate.get("bound")),
                    f"{duration(_get(record, path, 'timings', 'optimize'))} ({status})",
                ]
            )
        header = [
            "objective",
            "mean cost",
            "variance",
            f"CVaR 0.99 of {metric}, in sample / held out",
            f"97% bound on {metric} (300 blocks)",
            "optimization",
        ]
        return markdown(header, rows)

    return Table(name, files, tuple(commands), render)


STARTS = ("--starts", "8", "--candidates", "4")
"""The several-starts arm: eight starts, the four best distinct optima screened by certificate."""


def several_starts(name: str, files: tuple[str, ...], case: tuple[str, ...], seeds: range) -> Table:
    """A table of `assay run CASE` per seed from one start beside `STARTS`, each pair on the
    same sample set and certificate draws (the seed's), without the end-point challenge, which
    does not change a bound.

    Per seed it shows the initial design's certified bound, the optimum and certified bound of
    one start, and those of the several starts' winner with every screened candidate's bound;
    a last row gives the spread over the seeds where there are several. Times are left to
    `python -m benchmarks design`, which measures them side by side on a quiet machine.
    """
    commands = []
    for seed in seeds:
        common = ("run", *case, "--seed", str(seed), "--no-challenge")
        commands.append(_run(f"one-start-{seed}", *common, done=_RUN_FILES))
        commands.append(_run(f"starts-{seed}", *common, *STARTS, done=_RUN_FILES))

    def render(runs: Mapping[str, Path]) -> str:
        rows, single, several = [], [], []
        for seed in seeds:
            one, many = runs[f"one-start-{seed}"], runs[f"starts-{seed}"]
            one_summary, many_summary = _summary(one), _summary(many)
            one_path, many_path = one / "summary.json", many / "summary.json"
            first = _get(one_summary, one_path, "optimized")
            best = _get(many_summary, many_path, "optimized")
            screened = [
                f"**{digits(c['bound'])}**" if c["winner"] else digits(c["bound"])
                for c in _get(many_summary, many_path, "candidates")
            ]
            single.append(first["bound"])
            several.append(best["bound"])
            status = _get(one_summary, one_path, "optimization", "status")
            initial = _get(one_summary, one_path, "initial")
            rows.append(
                [
                    str(seed),
                    digits(initial["bound"]),
                    f"{digits(first['mean'])}, {status}",
                    digits(first["bound"]),
                    digits(best["mean"]),
                    ", ".join(screened),
                    digits(best["bound"]),
                ]
            )
        if len(seeds) > 1:
            rows.append(
                [
                    "spread over seeds",
                    "",
                    "",
                    f"{digits(min(single))} to {digits(max(single))}",
                    "",
                    "",
                    f"{digits(min(several))} to {digits(max(several))}",
                ]
            )
        header = [
            "seed",
            "initial design: 97% bound",
            "one start: mean cost, status",
            "one start: 97% bound",
            "8 starts: winner's mean cost",
            "screened bounds (200 blocks; winner in bold)",
            "8 starts: 97% bound",
        ]
        return markdown(header, rows)

    return Table(name, files, tuple(commands), render)


TABLES: tuple[Table, ...] = (
    Table(
        "agv",
        ("README.md", "docs/agv.md"),
        (
            _run("paper", "run", "agv", "--variant", "paper", done=_RUN_FILES),
            _run("corrected", "run", "agv", done=_RUN_FILES),
        ),
        render_agv,
    ),
    Table(
        "agv-ablation",
        ("docs/agv.md",),
        (_run("ablation", "ablate", "agv", "--variant", "paper", done=("ablation.json",)),),
        ablation_renderer("mean cost", "{:.3f}".format, details=False),
    ),
    Table(
        "manipulation",
        ("docs/manipulation.md",),
        (
            _run("paper", "run", "manipulation", "--variant", "paper", done=_RUN_FILES),
            _run(
                "network-key-18",
                *("run", "manipulation", "--variant", "paper", "--option", "network_key=18"),
                done=_RUN_FILES,
            ),
            _run("corrected", "run", "manipulation", done=_RUN_FILES),
            _run(
                "paper-position",
                *("sensitivity", "manipulation", "--variant", "paper"),
                *("--design", "{table}/paper/design.json", "--metric", "position_error"),
                *("--blocks", "300", "--holdout", "100"),
                done=("certificate-sensitivity.json",),
            ),
        ),
        render_manipulation,
    ),
    Table(
        "manipulation-ablation",
        ("docs/manipulation.md",),
        (
            _run(
                "ablation", "ablate", "manipulation", "--variant", "paper", done=("ablation.json",)
            ),
        ),
        ablation_renderer("mean squared error", digits, details=True),
    ),
    tail_objectives(
        "tail-manipulation",
        ("docs/risk.md",),
        ("manipulation", "--variant", "paper", "--option", "network_key=18"),
        "cost",
        {
            "mean-variance": "mean + 0.1*variance",
            "cvar-95": "mean + 0.1*variance + 2*cvar(0.95)",
            "cvar-99": "mean + 0.1*variance + 2*cvar(0.99)",
        },
    ),
    tail_objectives(
        "tail-agv",
        ("docs/risk.md",),
        ("agv",),
        "max_estimation_error",
        {
            "mean-variance": "mean + 0.1*variance",
            "cvar-cost": "mean + 0.1*variance + 2*cvar(0.95)",
            "cvar-metric": "mean + 0.1*variance + 10*cvar(0.95, max_estimation_error)",
        },
    ),
    several_starts("starts-agv", ("docs/risk.md",), ("agv",), range(5)),
    several_starts(
        "starts-manipulation",
        ("docs/risk.md",),
        ("manipulation", "--variant", "paper", "--option", "network_key=18"),
        range(1),
    ),
    Table(
        "soundness-battery",
        ("docs/soundness.md",),
        (
            Command(
                "full",
                ("coverage", "--battery", "full", "--out", "{out}/battery.json"),
                ("battery.json",),
            ),
        ),
        battery_renderer("full"),
    ),
    Table(
        "soundness-pot",
        ("docs/soundness.md",),
        (
            Command(
                "pot",
                ("coverage", "--battery", "pot", "--out", "{out}/battery.json"),
                ("battery.json",),
            ),
        ),
        battery_renderer("pot"),
    ),
)
"""Every results table of README.md and docs/*.md that an `assay` command produces."""


# --- the command --------------------------------------------------------------------------------


def _write(root: Path, table: Table, regions: Sequence[Region], content: str) -> None:
    """Replace the table's regions in its files, reading each file afresh (others may have
    changed it since it was scanned) and writing it only when it changes."""
    for file in dict.fromkeys(region.path for region in regions):
        path = root / file
        text = path.read_text(encoding="utf-8")
        new = replace_regions(text, file, {table.name: content})
        if new != text:
            atomic_write_bytes(path, new.encode("utf-8"))
            _say(f"{table.name}: rewrote the table in {file}")
        else:
            _say(f"{table.name}: {file} is up to date")


def _runs(root: Path, table: Table) -> dict[str, Path]:
    return {c.label: root / RESULTS / table.name / c.label for c in table.commands}


def check(root: Path, tables: Sequence[Table], regions: Mapping[str, Sequence[Region]]) -> int:
    """Render every table from the runs there and compare: 0 when the documents agree, else 1."""
    try:
        commit: Any = code_identity()["commit"]
    except ResultsError:
        commit = None
    failed = 0
    for table in tables:
        runs = _runs(root, table)
        missing = [c.label for c in table.commands if not finished(runs[c.label], c)]
        if missing:
            failed += 1
            print(
                f"{table.name}: cannot check: no finished run in "
                + ", ".join(str(RESULTS / table.name / label) for label in missing)
                + f" (`python -m benchmarks.results --only {table.name}` makes it)"
            )
            continue
        content = render(table, runs)
        older = {str((read_stamp(out) or {}).get("commit", ""))[:7] for out in runs.values()}
        if commit is not None and older != {commit[:7]}:
            print(
                f"{table.name}: note: its runs are of commit {_join(sorted(older))}, "
                f"the checkout is at {commit[:7]}"
            )
        for region in regions[table.name]:
            text = (root / region.path).read_text(encoding="utf-8")
            current = region_text(text, region)
            if current == content:
                print(f"{table.name}: {region.path}:{region.open} agrees with its runs")
                continue
            failed += 1
            print(f"{table.name}: {region.path}:{region.open} differs from what its runs give:")
            diff = difflib.unified_diff(
                current.splitlines(),
                content.splitlines(),
                "in the file",
                "from the runs",
                lineterm="",
            )
            print("\n".join(diff))
    return 1 if failed else 0


def _list(root: Path, tables: Sequence[Table], regions: Mapping[str, Sequence[Region]]) -> None:
    for table in tables:
        where = ", ".join(f"{r.path}:{r.open}" for r in regions[table.name])
        print(f"{table.name} ({where})")
        for command in table.commands:
            out = root / RESULTS / table.name / command.label
            stamp = read_stamp(out)
            if stamp is None:
                state = "not run"
            elif finished(out, command):
                state = f"finished {stamp['finished']} at commit {str(stamp.get('commit'))[:7]}"
            else:
                state = f"started {stamp.get('started')}, not finished"
            print(f"  assay {shlex.join(command.argv(table.name))}  [{state}]")


def main(
    argv: Sequence[str] | None = None,
    *,
    root: Path = ROOT,
    tables: Sequence[Table] = TABLES,
    execute: Execute = run_assay,
) -> int:
    """`python -m benchmarks.results [--only NAME ...] [--list] [--check] [--render]`; the exit
    status.

    `root` (the repository), `tables` (the registry) and `execute` (how an `assay` command is
    run) are for tests.
    """
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.results",
        description="Re-run the commands behind the results tables of README.md and docs/*.md "
        "and rewrite the tables.",
    )
    parser.add_argument(
        "--only", nargs="+", action="extend", metavar="NAME", help="only these tables"
    )
    parser.add_argument("--list", action="store_true", help="list the tables and their runs")
    parser.add_argument(
        "--check",
        action="store_true",
        help="render from the runs there, run nothing; exit 1 if a table would change",
    )
    parser.add_argument(
        "--render",
        action="store_true",
        help="render from the runs there and rewrite the tables, run nothing (after a change "
        "to a renderer, not to what the commands compute)",
    )
    args = parser.parse_args(argv)
    try:
        regions = scan(root, tables)
        chosen = list(tables)
        if args.only:
            names = [table.name for table in tables]
            unknown = sorted(set(args.only) - set(names))
            if unknown:
                raise ResultsError(f"--only: no table is called {unknown}; the tables are {names}")
            chosen = [table for table in tables if table.name in args.only]
        if args.list:
            _list(root, chosen, regions)
            return 0
        if args.check:
            return check(root, chosen, regions)
        if args.render:
            for table in chosen:
                runs = _runs(root, table)
                missing = [c.label for c in table.commands if not finished(runs[c.label], c)]
                if missing:
                    raise ResultsError(
                        f"{table.name}: no finished run in {', '.join(missing)}; "
                        f"`python -m benchmarks.results --only {table.name}` makes them"
                    )
                _write(root, table, regions[table.name], render(table, runs))
            return 0
        code = code_identity()
        for table in chosen:
            runs = {c.label: ensure(table, c, code, root, execute) for c in table.commands}
            _write(root, table, regions[table.name], render(table, runs))
    except ResultsError as error:
        print(f"results: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"results: interrupted; what was done is kept in {RESULTS}/, and the same command "
            "resumes it",
            file=sys.stderr,
        )
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
