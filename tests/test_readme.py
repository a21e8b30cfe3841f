"""The README is a front door (issue 26): at most 250 lines, the two commands
first, and every command it shows runs as shown.

- `make demo` and `make test` are its first two code blocks, and both are
  targets of the Makefile that do what the README says;
- every command in a README code block is one of: a `make` target of the
  Makefile; a `mavctl` or `sim-bridge` command that the real argument parser
  takes (abbreviations off, so that a renamed option fails here), the cheap
  ones (--help, `mavctl params ...`) also run for real; or a command of
  another program, listed in EXTERNAL with what is checked of it;
- the `mavctl` / `sim-bridge` / `make` commands in the ```sh blocks of
  docs/*.md parse the same way;
- every relative link in README.md and docs/*.md points to a file that
  exists.

Commands the README shows before their code has landed in this tree are
listed in PENDING_* below: they are expected to fail to parse, and the test
says so when one starts to parse, so that its entry is removed then.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mavctl.cli import build_parser as mavctl_parser
from sim_bridge.cli import build_parser as sim_bridge_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 250

# Pages being written elsewhere, which the link check tolerates missing (none
# now); remove a name once its page has landed.
OTHERS_PAGES: set = set()

# Commands the README shows whose code is being written elsewhere (none now).
# Each must still fail to parse here; when it parses, remove its entry.
PENDING_COMMANDS: dict = {}
# Options of existing commands, likewise: the command is parsed without the
# option (and its value), and must not yet parse with it.
PENDING_OPTIONS: dict = {}
# Files the pending commands above use, written with them.
PENDING_FILES: set = set()

# Commands of other programs in the README: the exact line, and what is
# checked of it here.
EXTERNAL = {
    "cd ~/PX4-Autopilot && make px4_sitl sihsim_quadx": "PX4's own Makefile, in the user's PX4 checkout",
    '../shared/px4-sih/start.sh "$(mktemp -d)"': "our PX4 SITL build beside the repository",
    "mavproxy.py --master=udpin:127.0.0.1:14550": "MAVProxy, installed by the test extra",
    "mavproxy.py --master=udpout:127.0.0.1:14560 --target-system=245 --target-component=191":
        "MAVProxy, installed by the test extra",
}

MAVCTL = ("mavctl", ".venv/bin/mavctl")
SIM_BRIDGE = ("sim-bridge", ".venv/bin/sim-bridge")
CHEAP_MAVCTL = {"params"}          # mavctl subcommands run for real (seconds, no flight)


# ------------------------------------------------------------------ reading
def code_blocks(path: Path) -> list[tuple[str, int, list[str]]]:
    """(language, first line number, lines) of each fenced block."""
    blocks, lang, start, body = [], None, 0, []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith("```"):
            if lang is None:
                lang, start, body = line[3:].strip(), n + 1, []
            else:
                blocks.append((lang, start, body))
                lang = None
        elif lang is not None:
            body.append(line)
    assert lang is None, f"{path.name}: a code block opened at line {start - 1} is never closed"
    return blocks


def commands(lines: list[str]) -> list[str]:
    """The commands of a block: continuation lines joined, blank lines and
    whole-line comments left out."""
    out, cur = [], ""
    for line in lines:
        s = line.rstrip()
        if s.endswith("\\"):
            cur += s[:-1] + " "
            continue
        s = (cur + s).strip()
        cur = ""
        if s and not s.startswith("#"):
            out.append(s)
    return out


def readme_commands() -> list[str]:
    return [c for _, _, body in code_blocks(README) for c in commands(body)]


def owned_pages() -> list[Path]:
    return sorted(p for p in (ROOT / "docs").glob("*.md") if f"docs/{p.name}" not in OTHERS_PAGES)


def docs_commands() -> list[tuple[str, str]]:
    """(page, command) of the mavctl / sim-bridge / make lines of the ```sh
    blocks of the docs pages this tree owns."""
    out = []
    for page in owned_pages():
        for lang, _, body in code_blocks(page):
            if lang != "sh":
                continue
            for c in commands(body):
                if shlex.split(c, comments=True)[0] in MAVCTL + SIM_BRIDGE + ("make",):
                    out.append((page.name, c))
    return out


def make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return {m.group(1) for m in re.finditer(r"^([A-Za-z0-9_.-]+)\s*:(?!=)", text, re.M)}


# ------------------------------------------------------------------ parsing
def _no_abbrev(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The parser and its subparsers with abbreviations off: `--param` must
    not pass for a renamed `--param-link`."""
    p.allow_abbrev = False
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                _no_abbrev(sub)
    return p


def parses(parser_fn, argv: list[str]) -> tuple[bool, str]:
    """(does the real parser take argv, what it said)."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            _no_abbrev(parser_fn()).parse_args(argv)
    except SystemExit as e:
        return e.code == 0, err.getvalue().strip()            # --help exits 0
    return True, ""


def _pending_command(argv: list[str]):
    for key, why in PENDING_COMMANDS.items():
        if tuple(argv[:len(key)]) == key:
            return key, why
    return None


def _without(argv: list[str], option: str) -> list[str]:
    """argv less `option` and its value (`--x V` or `--x=V`)."""
    out, skip = [], False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a == option:
            skip = i + 1 < len(argv) and not argv[i + 1].startswith("-")
            continue
        if a.startswith(option + "="):
            continue
        out.append(a)
    return out


def check_files(argv: list[str]) -> None:
    """The params files a command names exist (or are pending)."""
    for a in argv:
        for path in re.findall(r"(?:^|=)(params/[\w.-]+\.toml)$", a):
            if path in PENDING_FILES:
                assert not (ROOT / path).exists(), \
                    f"{path} has landed: remove it from PENDING_FILES in tests/test_readme.py"
            else:
                assert (ROOT / path).is_file(), f"{path}: no such file"


def check_mavctl(argv: list[str]) -> None:
    check_files(argv)
    pend = _pending_command(argv)
    if pend is not None:
        ok, _ = parses(mavctl_parser, argv)
        assert not ok, (f"`mavctl {' '.join(pend[0])}` parses now: remove it from PENDING_COMMANDS "
                        f"in tests/test_readme.py")
        pytest.xfail(f"pending: {pend[1]}")
    rest = argv
    for (cmd, option), why in PENDING_OPTIONS.items():
        if argv[:1] == [cmd] and any(a == option or a.startswith(option + "=") for a in argv):
            ok, _ = parses(mavctl_parser, argv)
            assert not ok, (f"`mavctl {cmd} {option}` parses now: remove it from PENDING_OPTIONS "
                            f"in tests/test_readme.py")
            rest = _without(rest, option)
    ok, said = parses(mavctl_parser, rest)
    assert ok, f"mavctl {' '.join(rest)}: {said}"


def check_sim_bridge(argv: list[str]) -> None:
    check_files(argv)
    ok, said = parses(sim_bridge_parser, argv)
    assert ok, f"sim-bridge {' '.join(argv)}: {said}"


def check_make(argv: list[str]) -> None:
    targets = make_targets()
    for t in argv:
        assert t in targets, f"make {t}: no such target in the Makefile ({', '.join(sorted(targets))})"


def check_external(line: str) -> None:
    assert line in EXTERNAL, (f"{line!r}: not a make, mavctl or sim-bridge command; "
                              "add it to EXTERNAL in tests/test_readme.py with what to check of it")
    if line.startswith("mavproxy.py"):
        here = Path(sys.executable).parent / "mavproxy.py"
        assert shutil.which("mavproxy.py") or here.exists(), "mavproxy.py is not installed"
    elif line.startswith("../shared/px4-sih/"):
        folder = ROOT.parent / "shared" / "px4-sih"
        if not folder.is_dir():
            pytest.skip(f"{folder} is not beside this checkout")
        assert os.access(folder / "start.sh", os.X_OK), f"{folder / 'start.sh'} is not executable"


def check_command(line: str) -> None:
    argv = shlex.split(line, comments=True)
    if argv[0] in MAVCTL:
        check_mavctl(argv[1:])
    elif argv[0] in SIM_BRIDGE:
        check_sim_bridge(argv[1:])
    elif argv[0] == "make":
        check_make(argv[1:])
    else:
        check_external(line)


def _cheap(argv: list[str]) -> bool:
    if argv[0] not in MAVCTL + SIM_BRIDGE or _pending_command(argv[1:]):
        return False
    return "--help" in argv or (argv[0] in MAVCTL and argv[1] in CHEAP_MAVCTL)


# ------------------------------------------------------------------ tests
def test_readme_is_short_and_starts_with_the_two_commands():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_LINES, f"README.md has {len(lines)} lines, more than {MAX_LINES}"
    blocks = code_blocks(README)
    assert [commands(b) for _, _, b in blocks[:2]] == [["make demo"], ["make test"]]
    # the title and one sentence of what this is, then the two commands
    assert blocks[1][1] <= 12, f"`make test` is on line {blocks[1][1]}, not among the first lines"
    before = [l for l in lines[:blocks[0][1] - 2] if l.strip() and not l.startswith("#")]
    assert len(before) <= 2, f"more than a sentence before the two commands: {before}"


def test_the_two_commands_are_what_the_readme_says():
    text = (ROOT / "Makefile").read_text()
    recipe = {m.group(1): m.group(2) for m in
              re.finditer(r"^(demo|test):[^\n]*\n((?:\t[^\n]*\n)+)", text, re.M)}
    assert "mavctl demo" in recipe["demo"]             # sets up .venv, flies, ends with a report
    assert "pytest" in recipe["test"]                  # sets up .venv, runs the suite
    assert re.search(r"^demo:.*\$\(BIN\)/mavctl", text, re.M) and re.search(r"^test:.*\$\(BIN\)/mavctl", text, re.M)


def test_readme_code_blocks_are_shell_commands():
    for lang, start, _ in code_blocks(README):
        assert lang == "sh", f"README.md line {start - 1}: a code block is a shell command (```sh), not {lang!r}"


@pytest.mark.parametrize("line", readme_commands(), ids=str)
def test_readme_command_parses(line):
    check_command(line)


@pytest.mark.parametrize("page,line", docs_commands(), ids=[f"{p}: {c}" for p, c in docs_commands()])
def test_docs_command_parses(page, line):
    check_command(line)


@pytest.mark.parametrize("line", [c for c in readme_commands() if _cheap(shlex.split(c, comments=True))], ids=str)
def test_readme_cheap_command_runs(line, tmp_path):
    """Run for real, from a directory that has the repository's params/."""
    argv = shlex.split(line, comments=True)
    (tmp_path / "params").symlink_to(ROOT / "params")
    module = "mavctl" if argv[0] in MAVCTL else "sim_bridge"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-m", module, *argv[1:]], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"{line}: exit {r.returncode}: {r.stderr.strip()[-500:]}"


def test_some_commands_run_for_real():
    cheap = [c for c in readme_commands() if _cheap(shlex.split(c, comments=True))]
    assert any(c.split()[1:2] == ["params"] for c in cheap), cheap


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _pages() -> list[Path]:
    return [README] + sorted((ROOT / "docs").glob("*.md"))


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_to_files(page):
    missing = []
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue                                       # a URL, or an anchor on this page
        path = (page.parent / target.split("#")[0]).resolve()
        try:
            rel = path.relative_to(ROOT).as_posix()
        except ValueError:
            rel = None
        if not path.exists() and rel not in OTHERS_PAGES:
            missing.append(target)
    assert not missing, f"{page.relative_to(ROOT)}: links to missing files: {missing}"


def test_the_other_pages_are_linked_from_the_readme_and_the_index():
    for page in (README, ROOT / "docs" / "index.md"):
        text = page.read_text()
        for other in sorted(OTHERS_PAGES) + ["docs/link.md"]:
            name = other if page == README else other.removeprefix("docs/")
            assert f"]({name})" in text, f"{page.relative_to(ROOT)} does not link {other}"


def test_every_docs_page_is_in_the_index():
    index = (ROOT / "docs" / "index.md").read_text()
    for p in (ROOT / "docs").glob("*.md"):
        if p.name != "index.md":
            assert f"]({p.name})" in index, f"docs/index.md does not list {p.name}"
