"""The README and the manual are executable: every Python block and every shell command in them runs here.

The harness reads whatever README.md and the pages of the manual (docs/*.md, docs/api/*.md) hold. Each
fenced ``python``, ``bash``/``sh``/``shell`` block runs
in a fresh empty folder (a subprocess: ``python -c`` or ``bash``, with ``safe-nav`` and ``python`` this
checkout's). A ``text`` block that follows a code block directly (nothing but blank lines between) is
that block's expected stdout and must match it line for line. A ``text`` block whose lines start with
``$ `` is a transcript: each ``$ command`` runs, and what it prints (stdout and stderr) must be the lines
below it. Other ``text`` blocks are prose.

HTML comments right before a block mark it (several may stand on consecutive lines)::

    <!-- readme-test: fixture -->              run in a folder holding runs/SafeLandNav-v0/default,
                                              runs/SafeLandNav-v0/n1000 and runs/small: a small run
                                              folder built once per session (conftest.small_run):
                                              runs/small is that folder whole, as the command in
                                              docs/cli.md makes it (a test checks that the command is
                                              conftest's); the other two hold its training files, with
                                              its 5-episode checkpoint as policy_ep600.zip
    <!-- readme-test: replace "OLD" "NEW" -->  run the block with OLD replaced by NEW (a documented fast
                                              substitute for a long command); OLD must be in the block
    <!-- readme-test: skip: REASON -->         not runnable, and why (a reason is required)
    <!-- readme-test: output varies: REASON --> (before a text block) its output is not compared

A marker that is malformed, unknown, or not followed by a block fails, so the markings cannot go stale.
The same file checks that every dotted name of the packages that the README and the manual show
(``verifier.safe_set``) exists, and that every "design.md section N" that the code cites is a section of
docs/design.md.
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.glob("*.md")), *sorted(DOCS.glob("api/*.md"))]
CODE_LANGS = {"python": "python", "bash": "shell", "sh": "shell", "shell": "shell", "console": "shell"}
FENCE = re.compile(r"^```\s*([\w+-]*)\s*$")
MARKER = re.compile(r"^\s*<!--\s*readme-test:\s*(.*?)\s*-->\s*$")
REPLACE = re.compile(r'^replace\s+("(?:[^"\\]|\\.)*")\s+("(?:[^"\\]|\\.)*")$')
TIMEOUT = 900
FIXTURE_FILES = ("env_config.json", "data.npz", "model.pt", "model_report.json", "error_bound.json",
                 "policy_report.json")


@dataclass
class Block:
    lang: str
    code: str
    line: int  # 1-based line of the opening fence
    markers: list[str] = field(default_factory=list)
    page: str = "README.md"  # the file, relative to the repository root
    output: Block | None = None  # the text block right after a code block

    @property
    def kind(self) -> str:
        return CODE_LANGS.get(self.lang, self.lang or "text")

    def marker(self, name: str) -> str | None:
        for m in self.markers:
            if m == name or m.startswith(name + ":"):
                return m[len(name) + 1:].strip() if m != name else ""
        return None

    @property
    def replacements(self) -> list[tuple[str, str]]:
        out = []
        for m in self.markers:
            match = REPLACE.match(m)
            if match:
                out.append((json.loads(match.group(1)), json.loads(match.group(2))))
        return out

    @property
    def transcript(self) -> bool:
        return self.kind == "text" and self.code.lstrip().startswith("$ ")


def _check_marker(text: str, where: str) -> str:
    if text == "fixture" or REPLACE.match(text):
        return text
    for name in ("skip", "output varies"):
        if text.startswith(name + ":"):
            if len(text[len(name) + 1:].strip()) < 10:
                raise ValueError(f"{where}: '{name}' needs a reason: {text!r}")
            return text
    raise ValueError(f"{where}: unknown readme-test marker {text!r} (fixture, replace \"OLD\" "
                     "\"NEW\", skip: REASON, output varies: REASON)")


def parse(text: str, page: str = "README.md") -> list[Block]:
    """The fenced blocks of a page (its path relative to the repository root in ``page``), with their
    markers; raises ValueError on a stale or bad marker."""
    lines = text.splitlines()
    blocks: list[Block] = []
    pending: list[tuple[int, str]] = []
    last_code: Block | None = None  # a code block whose output block may follow
    i = 0
    while i < len(lines):
        line = lines[i]
        marker = MARKER.match(line)
        fence = FENCE.match(line)
        if marker:
            pending.append((i + 1, _check_marker(marker.group(1), f"{page}:{i + 1}")))
        elif fence:
            start, lang = i + 1, fence.group(1).lower()
            body: list[str] = []
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                body.append(lines[i])
                i += 1
            if i == len(lines):
                raise ValueError(f"{page}:{start}: unclosed code fence")
            block = Block(lang, "\n".join(body) + "\n", start, [m for _, m in pending], page=page)
            pending = []
            if block.kind == "text" and last_code is not None and not block.transcript:
                last_code.output = block
            for m in block.markers:
                if m.startswith("output varies") and block.kind != "text":
                    raise ValueError(f"{page}:{start}: 'output varies' marks a text block, not {lang}")
            last_code = block if block.kind in ("python", "shell") else None
            blocks.append(block)
        elif line.strip():
            if pending:
                raise ValueError(f"{page}:{pending[0][0]}: readme-test marker not followed by a code "
                                 "block")
            last_code = None
        i += 1
    if pending:
        raise ValueError(f"{page}:{pending[0][0]}: readme-test marker at the end, without a block")
    for b in blocks:
        for old, _ in b.replacements:
            if old not in b.code:
                raise ValueError(f"{page}:{b.line}: replace marker: {old!r} is not in the block")
        if b.kind == "text" and (b.marker("fixture") is not None or b.replacements) and not b.transcript:
            raise ValueError(f"{page}:{b.line}: a text block runs nothing; mark the code block instead")
    return blocks


BLOCKS = [b for page in PAGES for b in parse(page.read_text(encoding="utf-8"), str(page.relative_to(ROOT)))]
RUNNABLE = [b for b in BLOCKS if (b.kind in ("python", "shell") or b.transcript) and b.marker("skip") is None]


def test_every_code_block_runs_or_says_why_not() -> None:
    runnable_or_skipped = [b for b in BLOCKS if b.kind in ("python", "shell")]
    assert {b.page for b in runnable_or_skipped} >= {"README.md", "docs/verification.md"}, "no code blocks?"
    for b in runnable_or_skipped:
        assert b in RUNNABLE or b.marker("skip"), (b.page, b.line)
    unknown = sorted({b.lang for b in BLOCKS if b.kind not in ("python", "shell", "text", "yaml", "json")})
    assert not unknown, f"code blocks in languages the harness does not run: {unknown}"


def test_the_harness_refuses_stale_markers() -> None:
    with pytest.raises(ValueError, match="not followed by a code block"):
        parse("<!-- readme-test: fixture -->\nsome prose\n```python\nprint(1)\n```\n")
    with pytest.raises(ValueError, match="needs a reason"):
        parse("<!-- readme-test: skip: -->\n```bash\nls\n```\n")
    with pytest.raises(ValueError, match="unknown readme-test marker"):
        parse("<!-- readme-test: sometimes -->\n```bash\nls\n```\n")
    with pytest.raises(ValueError, match="is not in the block"):
        parse('<!-- readme-test: replace "--episodes 600" "--episodes 2" -->\n```bash\nls\n```\n')
    (code,) = [b for b in parse("```python\nprint(1)\n```\n\n```text\n1\n```\n") if b.kind == "python"]
    assert code.output is not None and code.output.code == "1\n"


@pytest.fixture(scope="session")
def readme_fixture(small_run, tmp_path_factory) -> Path:
    """A folder with runs/small, the session's small run folder whole, and runs/SafeLandNav-v0/default and
    runs/SafeLandNav-v0/n1000: its training files, its 5-episode checkpoint as policy_ep600.zip (and ep1 as
    ep100 and ep300)."""
    source = small_run[0]
    root = tmp_path_factory.mktemp("readme_fixture")
    shutil.copytree(source, root / "runs" / "small")
    for name in ("default", "n1000"):
        run = root / "runs" / "SafeLandNav-v0" / name
        run.mkdir(parents=True)
        for f in FIXTURE_FILES:
            if (source / f).is_file():
                shutil.copy2(source / f, run / f)
        shutil.copy2(source / "policy_ep5.zip", run / "policy_ep600.zip")
        for ep in (100, 300):
            shutil.copy2(source / "policy_ep1.zip", run / f"policy_ep{ep}.zip")
    return root


def _workdir(block: Block, request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    if block.marker("fixture") is None:
        return tmp_path
    fixture = request.getfixturevalue("readme_fixture")
    work = tmp_path / "fixture"
    shutil.copytree(fixture, work)
    return work


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    env["COLUMNS"] = "120"
    return env


SHELL_PRELUDE = """set -euo pipefail
safe-nav() { "$READMETEST_PYTHON" -m safe_nav.cli "$@"; }
python() { "$READMETEST_PYTHON" "$@"; }
"""


def _run(kind: str, code: str, cwd: Path, merge_stderr: bool = False) -> subprocess.CompletedProcess:
    env = _environment()
    env["READMETEST_PYTHON"] = sys.executable
    argv = [sys.executable, "-c", code] if kind == "python" else ["bash", "-c", SHELL_PRELUDE + code]
    return subprocess.run(argv, cwd=cwd, env=env, text=True, timeout=TIMEOUT, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT if merge_stderr else subprocess.PIPE)


def _lines(text: str) -> list[str]:
    return [line.rstrip() for line in text.strip("\n").splitlines()]


# every block is a user's command or script, a subprocess of its own (most train, verify or reproduce):
# the fast lane (-m "not expensive") runs the harness's own tests only
@pytest.mark.expensive
@pytest.mark.parametrize("block", RUNNABLE, ids=[f"{b.page}:{b.line}-{b.kind}" for b in RUNNABLE])
def test_readme_block(block: Block, request: pytest.FixtureRequest, tmp_path: Path) -> None:
    cwd = _workdir(block, request, tmp_path)
    code = block.code
    for old, new in block.replacements:
        code = code.replace(old, new)
    where = f"{block.page}:{block.line}"
    if block.transcript:
        command, expected = None, []
        pairs: list[tuple[str, list[str]]] = []
        for line in code.splitlines():
            if line.startswith("$ "):
                command = line[2:]
                pairs.append((command, []))
            elif pairs:
                pairs[-1][1].append(line)
        for command, expected in pairs:
            result = _run("shell", command, cwd, merge_stderr=True)
            assert _lines(result.stdout) == _lines("\n".join(expected)), f"{where}: $ {command}"
        return
    result = _run(block.kind, code, cwd)
    assert result.returncode == 0, f"{where} failed ({result.returncode}):\n{result.stderr[-4000:]}"
    out = block.output
    if out is not None and out.marker("output varies") is None:
        assert _lines(result.stdout) == _lines(out.code), f"{where}: the printed output differs from " \
            f"{block.page}:{out.line}:\n{result.stdout}"


# ------------------------------------------------------------------------------ the fixture's command
SMALL_RUN_OUT = "runs/small"


def _small_run_argv() -> list[str]:
    """The argv that conftest.small_run hands to ``safe-nav``, its ``--out`` left out (read from its
    source, so that the manual's command cannot drift from the fixture it documents)."""
    tree = ast.parse((ROOT / "tests" / "conftest.py").read_text(encoding="utf-8"))
    (function,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "small_run"]
    calls = [n for n in ast.walk(function) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "main"]
    (argv,) = [c.args[0] for c in calls]
    words = [e.value if isinstance(e, ast.Constant) else None for e in argv.elts]
    out = words.index("--out")
    assert words[out + 1] is None, "conftest.small_run's --out is its temporary folder"
    return words[:out] + words[out + 2:]


def test_the_manual_shows_the_command_that_makes_the_fixture() -> None:
    """docs/cli.md shows the command that makes runs/small; conftest.small_run runs the same one, so the
    outputs shown beside runs/small are what that command's folder gives."""
    commands = [shlex.split(line) for b in BLOCKS if b.page == "docs/cli.md" and b.kind == "shell"
                for line in b.code.splitlines() if line.startswith("safe-nav run ")]
    assert commands, "docs/cli.md shows no safe-nav run command"
    (argv,) = [c for c in commands if SMALL_RUN_OUT in c]
    out = argv.index("--out")
    assert argv[out + 1] == SMALL_RUN_OUT
    assert argv[1:out] + argv[out + 2:] == _small_run_argv()


# ------------------------------------------------------------------------------ names the pages show
PACKAGES = ("verifier", "training", "safe_nav_envs", "safe_nav_core", "safe_nav")
DOTTED = re.compile(r"(?<![\w./-])(" + "|".join(PACKAGES) + r")((?:\.[A-Za-z_]\w*)+)")


def _resolve(dotted: str) -> object:
    """The object a dotted name denotes: the longest importable module prefix, then attributes."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise ModuleNotFoundError(dotted)


IMPORT = re.compile(r"^\s*from\s+((?:" + "|".join(PACKAGES) + r")(?:\.\w+)*)[ \t]+import[ \t]+"
                    r"(?:\(([\w\s,]+)\)|([\w \t,]+))", re.MULTILINE)


def shown_names(text: str) -> set[str]:
    """Every dotted name of the packages in a page (prose, inline code and blocks), file names left out,
    and every name a block imports from them (``from verifier import verify`` shows ``verifier.verify``)."""
    names = set()
    for match in DOTTED.finditer(text):
        name = match.group(1) + match.group(2)
        if not re.search(r"\.(py|md|json|npz|pt|zip|yaml|png)$", name):
            names.add(name)
    for match in IMPORT.finditer(text):
        imported = (match.group(2) or match.group(3)).split(",")
        names |= {f"{match.group(1)}.{n.strip()}" for n in imported if n.strip()}
    return names


def test_every_dotted_name_the_pages_show_exists() -> None:
    missing = {}
    for page in PAGES:
        for name in sorted(shown_names(page.read_text(encoding="utf-8"))):
            try:
                _resolve(name)
            except (AttributeError, ModuleNotFoundError) as err:
                missing[f"{page.relative_to(ROOT)}: {name}"] = repr(err)
    assert not missing, missing


def test_the_name_check_catches_a_wrong_name() -> None:
    assert shown_names("`verifier.maximal_safe_set.safe_set(env)`, verifier/plots.py, training.load_bound") \
        == {"verifier.maximal_safe_set.safe_set", "training.load_bound"}
    assert shown_names("```python\nfrom verifier import verify, VerifiedPolicy  # noqa\n```") \
        == {"verifier.verify", "verifier.VerifiedPolicy"}
    with pytest.raises(AttributeError):
        _resolve("verifier.maximal_safe_set.no_such_function")


# ------------------------------------------------------------------------------ the design page
DESIGN = DOCS / "design.md"
CITATION = re.compile(r"design\.md(?:#(?P<anchor>[\w-]+))?(?P<tail>[^\n]{0,40})")
SECTION_NUMBERS = re.compile(r"^[,\s]*(?:sections?|sec\.)?\s*(?P<numbers>\d+(?:\s*(?:,|and)\s*\d+)*)")


def headings(page: Path) -> list[tuple[str, str]]:
    """A page's headings outside code blocks: (text, anchor), the anchor as MkDocs' toc extension and
    GitHub make it (lower case, punctuation dropped, spaces to hyphens)."""
    found, fence = [], False
    for line in page.read_text(encoding="utf-8").splitlines():
        fence = fence != line.startswith("```")
        heading = None if fence else re.match(r"^#{1,4}\s+(.*?)\s*$", line)
        if heading:
            slug = re.sub(r"[^\w\s-]", "", heading.group(1).lower().replace("`", ""))
            found.append((heading.group(1), re.sub(r"\s+", "-", slug.strip())))
    return found


def design_sections() -> tuple[set[int], set[str]]:
    """The numbers of docs/design.md's numbered headings ("## 4. ...") and the anchors of all its headings."""
    numbers = {int(m.group(1)) for text, _ in headings(DESIGN) if (m := re.match(r"(\d+)\.\s", text))}
    return numbers, {anchor for _, anchor in headings(DESIGN)}


def test_the_readme_links_into_the_manual_resolve() -> None:
    """MkDocs checks the manual's own links (mkdocs build --strict); this checks the README's."""
    links = re.findall(r"\]\((docs/[^)#\s]+)(?:#([\w-]+))?\)", README.read_text(encoding="utf-8"))
    assert len(links) >= 10, links
    for target, anchor in links:
        path = ROOT / target
        assert path.is_file(), target
        if anchor:
            assert anchor in {a for _, a in headings(path)}, f"README.md: no heading {target}#{anchor}"


def design_citations() -> list[tuple[str, int | None, str | None]]:
    """Every citation of design.md in the code and the pages: (where, section number, anchor)."""
    files = [p for p in ROOT.rglob("*.py") if not {"site", "build", ".git"} & set(p.relative_to(ROOT).parts)]
    cited = []
    for path in [*files, *PAGES]:
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for match in CITATION.finditer(line):
                where = f"{path.relative_to(ROOT)}:{n}"
                numbers = SECTION_NUMBERS.match(match.group("tail"))
                if match.group("anchor"):
                    cited.append((where, None, match.group("anchor")))
                elif numbers:
                    cited += [(where, int(k), None) for k in re.findall(r"\d+", numbers.group("numbers"))]
                else:
                    cited.append((where, None, None))
    return cited


def test_every_design_md_citation_is_a_section_of_the_design_page() -> None:
    numbers, anchors = design_sections()
    cited = design_citations()
    assert len([c for c in cited if c[1] is not None]) >= 20, cited  # the modules' "design.md sec. N"
    wrong = [c for c in cited if (c[1] is not None and c[1] not in numbers)
             or (c[2] is not None and c[2] not in anchors)]
    assert not wrong, f"citations of design.md without such a section in docs/design.md: {wrong}"


def test_the_citation_reader_reads_every_form() -> None:
    found = {(n, a) for w, n, a in design_citations() if w.startswith("verifier/")}
    assert (4, None) in found and (9, None) in found
    tails = (" sec. 4)", ", sections 4 and 8)", ", 7 and 8).", " section 5).")
    assert [SECTION_NUMBERS.match(s).group("numbers") for s in tails] == ["4", "4 and 8", "7 and 8", "5"]
