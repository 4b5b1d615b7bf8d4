"""Every shell command README.md and docs/*.md show a user, run here at a tiny size (tests/readme_commands.toml).

A documented command that fails, hangs or prints something other than the docs say is caught: the code blocks
are read afresh on every run, a command without an entry in the list fails, so does an entry whose command left
the docs, and every entry that can run here runs in a fresh process, in a scratch folder (never the repository),
under a time limit.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
COMMANDS_FILE = Path(__file__).with_name("readme_commands.toml")
VENV = REPO / ".venv"
DEFAULT_TIMEOUT_S = 300
ENTRY_KEYS = {"doc", "smoke", "run", "skip", "known_broken", "expect", "timeout", "needs", "suites", "folder", "note"}
SHELL_LANGUAGES = {"sh", "bash", "shell", "zsh", "console", "shell-session", "terminal"}
PLAIN_LANGUAGES = {"", "text", "txt", "plain", "none"}
# In a block with no language only lines that start like a command count (the rest is a layout, a listing, ...).
COMMAND_START = re.compile(
    r"^(?:[A-Z_][A-Z0-9_]*=\S*\s+)*"  # leading VAR=value assignments
    r"(?:make|magnet-bench|python3?|pip3?|git|ray|pytest|ruff|uv|cd|export|\.venv/bin/\S+|\./\S+)(?:\s|$)"
)
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>.*)$")

# Tiny copies of the suites (`suites = "tiny"`): every scale's budget cut to these, one agent a group
TINY_BUDGET = {"graph_episodes": 1, "episodes": 1, "seeds": 1, "eval_games": 1, "batch_games": 1, "block_episodes": 1}
# ... and the costliest learners at small sizes (MAGnet's updates at minibatch 64, MCTSNet's search dominate a tiny
# run), by the kept agent: MAGnet's variants under "magnet"
TINY_CONFIG = {"magnet": {"probe_games": 1, "graph_batch": 4, "batch_size": 4}, "mctsnet": {"simulations": 2}}


# -- reading the docs -------------------------------------------------------------------


def doc_files() -> list[Path]:
    """README.md and every page under docs/: the places a user reads commands from."""
    return [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def code_blocks(text: str) -> Iterator[tuple[str, int, list[str]]]:
    """(language, line number of the first line, lines) of each fenced block, dedented by its fence's indent."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening or (opening["fence"][0] == "`" and "`" in opening["info"]):
            i += 1
            continue
        indent, fence = len(opening["indent"]), opening["fence"]
        words = opening["info"].strip().split()
        language = words[0].lower().strip("{}.") if words else ""
        body: list[str] = []
        i += 1
        while i < len(lines):
            closing = FENCE.match(lines[i])
            if closing and closing["fence"].startswith(fence) and not closing["info"].strip():
                break
            line = lines[i]
            body.append(line[indent:] if line[:indent].strip() == "" else line.lstrip())
            i += 1
        yield language, i - len(body) + 1, body
        i += 1


def strip_comment(line: str) -> str:
    """The line without a shell comment: a `#` that starts a word outside quotes (`docs/X.md#anchor` stays)."""
    quote = ""
    for k, char in enumerate(line):
        if quote:
            quote = "" if char == quote else quote
        elif char in "'\"":
            quote = char
        elif char == "#" and (k == 0 or line[k - 1].isspace()):
            return line[:k].rstrip()
    return line.rstrip()


def block_commands(language: str, lines: list[str], first: int = 1) -> list[tuple[int, str]]:
    """(line number, command) of the shell commands in one block: a leading `$ ` stripped, lines continued with
    a backslash joined, comments dropped. In a console block with prompts only the prompted lines are commands
    (the others are output); in a block with no language only lines that start like a command."""
    if language not in SHELL_LANGUAGES | PLAIN_LANGUAGES:
        return []
    prompted = any(line.startswith("$ ") for line in lines)
    out = []
    k = 0
    while k < len(lines):
        start = k
        pieces = [lines[k].rstrip()]
        while pieces[-1].endswith("\\") and k + 1 < len(lines):
            k += 1
            pieces[-1] = pieces[-1][:-1].rstrip()
            pieces.append(lines[k].strip())
        k += 1
        line = " ".join(p for p in pieces if p).strip()
        if prompted and not line.startswith("$ "):
            continue
        command = strip_comment(line.removeprefix("$ ").strip())
        if not command or (language in PLAIN_LANGUAGES and not COMMAND_START.match(command)):
            continue
        out.append((first + start, command))
    return out


def doc_commands() -> dict[str, list[str]]:
    """Every documented command, with where it is written ("README.md:24")."""
    found: dict[str, list[str]] = {}
    for path in doc_files():
        for language, first, lines in code_blocks(path.read_text()):
            for number, command in block_commands(language, lines, first):
                found.setdefault(command, []).append(f"{path.relative_to(REPO)}:{number}")
    return found


def load_entries() -> list[dict]:
    """The entries of tests/readme_commands.toml, in their order."""
    return tomllib.loads(COMMANDS_FILE.read_text()).get("command", [])


# -- tiny suites ------------------------------------------------------------------------


def toml_value(value: object) -> str:
    """A value as TOML: the few types suite files hold (tables inline)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def toml_text(data: dict) -> str:
    """A suite file's tables as TOML text: [table], [[array of tables]], [table.sub] for a table of tables."""
    lines: list[str] = []

    def table(header: str, values: dict) -> None:
        lines.append(header)
        lines.extend(f"{json.dumps(k)} = {toml_value(v)}" for k, v in values.items())

    for key, value in data.items():
        if isinstance(value, list):
            for item in value:
                table(f"[[{key}]]", item)
        elif value and all(isinstance(v, dict) for v in value.values()):
            for name, sub in value.items():
                table(f"[{key}.{name}]", sub)
        else:
            table(f"[{key}]", value)
    return "\n".join(lines) + "\n"


def tiny_budget(budget: dict) -> dict:
    """A scale's budget cut to TINY_BUDGET (a stage left out stays out), evaluated once at its end."""
    out = {k: (min(v, TINY_BUDGET[k]) if k in TINY_BUDGET and v > 0 else v) for k, v in budget.items()}
    if "eval_every" in out:
        out["eval_every"] = max(1, out.get("episodes", 1))
    out.pop("checkpoint_episodes", None)
    return out


def tiny_suite(path: Path) -> str:
    """The suite file at `path` (checked as it is first) with every scale at a tiny budget and one agent a group:
    its first without self-attention (MAGnet's costliest module) where it has one, else its first."""
    from magnet.model.config import VARIANTS
    from magnet.suite import is_staged, load_suite

    load_suite(path)
    data = tomllib.loads(path.read_text())
    scales = data.get("scale", {})
    for name in scales:
        scales[name] = tiny_budget(scales[name])
    for group in data.get("train", []):
        cheap = [a for a in group["agents"] if a not in VARIANTS or not VARIANTS[a].self_attention]
        group["agents"] = (cheap or group["agents"])[:1]
        for name, budget in group.get("budget", {}).items():
            group["budget"][name] = tiny_budget(budget)
        tiny_config = TINY_CONFIG.get("magnet" if is_staged(group["agents"][0]) else group["agents"][0], {})
        for name in scales if tiny_config else ():
            group.setdefault("scale_config", {}).setdefault(name, {}).update(tiny_config)
    return toml_text(data)


def write_tiny_suites(work: Path) -> None:
    """A tiny copy of each suite in `work`, named like the suite: `magnet-bench suite NAME` run there (so every
    `make <suite>` target) reads ./NAME, a path to a suite file, before suites/NAME.toml."""
    from magnet.suite import SUITES_DIR, load_suite

    for path in sorted(SUITES_DIR.glob("*.toml")):
        (work / path.stem).write_text(tiny_suite(path))
    with contextlib.chdir(work):
        resolved = load_suite("table1").path.resolve()
    assert resolved == (work / "table1").resolve(), f"suite names no longer read ./NAME first ({resolved})"


# -- running ----------------------------------------------------------------------------


def make_scratch(root: Path) -> Path:
    """root/work: where a command runs, with what the documented commands read (.venv, Makefile, tests/data)
    linked in, so that everything they write (results/...) stays in the scratch folder; root/bin holds `make`."""
    work = root / "work"
    (work / "tests").mkdir(parents=True, exist_ok=True)
    for name, target in ((".venv", VENV), ("Makefile", REPO / "Makefile"), ("tests/data", REPO / "tests" / "data")):
        if not (work / name).exists():
            (work / name).symlink_to(target)
    real_make = shutil.which("make")
    if real_make:
        # The Makefile's install step is CI's own (.ci/run): `-o` takes the stamp as made, so no target
        # reinstalls the project from the scratch folder.
        wrapper = root / "bin" / "make"
        wrapper.parent.mkdir(exist_ok=True)
        wrapper.write_text(f'#!/bin/sh\nexec {real_make} -o .venv/.installed-stamp "$@"\n')
        wrapper.chmod(0o755)
    return work


def command_env(work: Path) -> dict[str, str]:
    """The environment of an activated .venv, with torch and OpenMP on one thread: on a 2-core CI machine
    running tests beside it, a second thread makes each small torch op about 50x slower. No test's variables."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "MAGNET_"))}
    env["PATH"] = os.pathsep.join([str(work.parent / "bin"), str(work / ".venv" / "bin"), env.get("PATH", "")])
    env.update(VIRTUAL_ENV=str(work / ".venv"), MPLBACKEND="Agg", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def run_command(command: str, work: Path, timeout_s: float) -> tuple[int | None, str]:
    """Run `command` with bash in `work`; (exit status, or None when it ran past `timeout_s`, and its output).
    It runs in its own session, so that whatever is left of it (workers, a fork server) is stopped after."""
    proc = subprocess.Popen(
        ["bash", "-eo", "pipefail", "-c", command], cwd=work, env=command_env(work), stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace", start_new_session=True,
    )  # fmt: skip
    try:
        output, _ = proc.communicate(timeout=timeout_s)
        status: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        status = None
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        output, _ = proc.communicate()
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    return status, output


def expected(entry: dict) -> list[str]:
    """The texts the entry's output must hold."""
    expect = entry.get("expect", [])
    return [expect] if isinstance(expect, str) else list(expect)


def entry_id(entry: dict) -> str:
    """A test id from the documented command, for -k."""
    return re.sub(r"[^\w.=:,-]+", "_", entry["doc"].removeprefix(".venv/bin/"))[:80]


ENTRIES = load_entries()


@pytest.fixture(scope="module")
def shared_folders() -> dict[str, Path]:
    """The scratch folders of `folder = NAME`, by name: its entries run in order on one worker (an xdist
    group) and share what they write, runs included, as the suites share their runs (none trains twice)."""
    return {}


def scratch_for(entry: dict, tmp_path: Path, request: pytest.FixtureRequest) -> Path:
    """The entry's scratch folder: its own, or its `folder` shared with the entries before it."""
    name = entry.get("folder")
    folders = request.getfixturevalue("shared_folders")
    if name in folders:
        return folders[name]
    work = make_scratch(request.getfixturevalue("tmp_path_factory").mktemp(name) if name else tmp_path)
    if entry.get("suites") == "tiny":
        write_tiny_suites(work)
    if name:
        folders[name] = work
    return work


# -- tests ------------------------------------------------------------------------------


def test_extraction_reads_the_forms_the_docs_use():
    """The docs will be rewritten; the extractor must keep reading prompts, continuations, comments, indented
    fences and console output, and leave other languages alone."""
    text = "\n".join([
        "```sh", "make demo    # a comment", "# only a comment", ".venv/bin/magnet-bench train ppo \\",
        "    --episodes 3", "see docs/PROTOCOL.md#game", "```", "",
        "  ```console", "  $ magnet-bench agents", "  heuristic  the reference", "  ```", "",
        "```", "magnet/   the game", "pip install -e '.[ray] #kept'  # dropped", "```", "",
        "```python", "import numpy", "```",
    ])  # fmt: skip
    found = [c for language, first, lines in code_blocks(text) for _, c in block_commands(language, lines, first)]
    assert found == [
        "make demo", ".venv/bin/magnet-bench train ppo --episodes 3", "see docs/PROTOCOL.md#game",
        "magnet-bench agents", "pip install -e '.[ray] #kept'",
    ]  # fmt: skip


def test_every_page_is_read():
    """The README and every page under docs/ are read, and the docs pages' commands are found where they are."""
    read = {path.relative_to(REPO).as_posix() for path in doc_files()}
    pages = {path.relative_to(REPO).as_posix() for path in (REPO / "docs").rglob("*.md")}
    assert "README.md" in read and pages <= read, sorted(pages - read)
    places = {place.rpartition(":")[0] for places in doc_commands().values() for place in places}
    with_commands = {
        page
        for page in pages
        if any(block_commands(language, lines) for language, _, lines in code_blocks((REPO / page).read_text()))
    }
    assert with_commands <= places, sorted(with_commands - places)


def test_entries_are_well_formed():
    """Each entry says how it is checked, in one way: a smoke form, as-is, or an honest reason to skip."""
    problems = []
    seen: set[str] = set()
    for entry in ENTRIES:
        doc = entry.get("doc", "?")
        ways = [k for k in ("smoke", "run", "skip") if k in entry]
        if unknown := set(entry) - ENTRY_KEYS:
            problems.append(f"{doc}: unknown keys {sorted(unknown)}")
        if len(ways) != 1:
            problems.append(f"{doc}: needs exactly one of smoke, run, skip (has {ways or 'none'})")
        if entry.get("run", "as-is") != "as-is":
            problems.append(f'{doc}: run must be "as-is" (a changed command is a smoke form)')
        if "skip" in entry and not str(entry["skip"]).strip():
            problems.append(f"{doc}: a skip needs its reason")
        if doc in seen:
            problems.append(f"{doc}: listed twice")
        seen.add(doc)
    assert not problems, "\n".join(problems)


def test_every_documented_command_has_an_entry():
    """A command added to the docs must be added to the list, or it goes unchecked."""
    listed = {entry["doc"] for entry in ENTRIES}
    missing = {command: where for command, where in doc_commands().items() if command not in listed}
    assert not missing, f"documented commands without an entry in {COMMANDS_FILE.name}:\n" + "\n".join(
        f"  {', '.join(where)}: {command}\n    [[command]]\n    doc = {json.dumps(command)}"
        for command, where in missing.items()
    )


def test_no_entry_is_stale():
    """An entry whose command left the docs (or was reworded) checks nothing the user sees."""
    documented = doc_commands()
    stale = [entry["doc"] for entry in ENTRIES if entry["doc"] not in documented]
    assert not stale, f"entries of {COMMANDS_FILE.name} not in the docs any more:\n" + "\n".join(stale)


@pytest.mark.parametrize(
    "entry",
    [
        pytest.param(e, id=entry_id(e), marks=[pytest.mark.xdist_group(e["folder"])] if e.get("folder") else [])
        for e in ENTRIES
    ],
)  # fmt: skip
def test_command(entry: dict, tmp_path: Path, request: pytest.FixtureRequest):
    """The documented command (or its smoke form) exits 0 within its time limit and prints what the docs say."""
    if "skip" in entry:
        pytest.skip(entry["skip"])
    if entry.get("needs") and importlib.util.find_spec(entry["needs"]) is None:
        pytest.skip(f"needs {entry['needs']}, not installed here (CI installs it)")
    if not (VENV / "bin" / "python").exists():
        pytest.skip(f"no {VENV}: the documented commands run from it (make install)")
    command = entry["doc"] if "run" in entry else entry["smoke"]
    if re.search(r"(^|[;&|]\s*)make\s", command) and not shutil.which("make"):
        pytest.skip("make is not installed")
    if entry.get("known_broken"):
        request.applymarker(pytest.mark.xfail(reason=entry["known_broken"], raises=AssertionError, strict=True))
    work = scratch_for(entry, tmp_path, request)
    timeout_s = entry.get("timeout", DEFAULT_TIMEOUT_S)
    status, output = run_command(command, work, timeout_s)
    tail = output[-4000:]
    assert status is not None, f"{command}\nran past {timeout_s} s (a hang?); its output ended:\n{tail}"
    assert status == 0, f"{command}\nexited {status}; its output ended:\n{tail}"
    absent = [text for text in expected(entry) if text not in output]
    assert not absent, f"{command}\nexited 0 but did not print {absent}; its output ended:\n{tail}"
