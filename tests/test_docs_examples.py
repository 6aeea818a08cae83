"""Every example of README.md and docs/*.md runs, doctest-style.

The fenced blocks are discovered generically, so that rewritten documentation stays tested:

- ``python`` blocks are executed in order, in one namespace per document, with a fresh
  temporary directory as the working directory; a block whose first line is a comment
  naming a ``.py`` file (``# gravity.py ...``) is also written to that file there (plugin
  examples), and into any ``--plugins-dir`` directory a later shell example names;
- ``bash`` / ``sh`` / ``shell`` / ``console`` blocks: each line (``$`` prompts and trailing
  comments removed, ``\\`` continuations joined) that begins with ``dnapgen`` runs through
  the CLI in that same directory, globs expanded there; ``export NAME=VALUE`` sets the
  environment; set-up lines (``pip``, ``python``, venvs, ``git``, ``cd``) are not run. Sizes
  are cut so that the whole file runs in seconds: ``--trials`` at most 4, ``--n`` at most
  4, ``--fig-trials`` 60 for reports. Every command must exit 0.
- A block preceded by the HTML comment ``<!-- example: no-run -->`` is skipped (for
  examples that need a cluster or files no one has).

The working directory sees the package's example recording at ``dnapgen/examples/`` (the
paths the docs use from a checkout) through a read-only symlink, and nothing else of the
repository: a documented ``--out profiles/default.json --force`` writes into the temporary
directory, never over the shipped profile.
"""

from __future__ import annotations

import glob
import os
import re
import shlex
import shutil
import warnings
from pathlib import Path

import pytest

from dnapgen.cli import main

ROOT = Path(__file__).resolve().parent.parent
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
SHELLS = {"bash", "sh", "shell", "console", "zsh"}
SETUP = {"pip", "pip3", "python", "python3", "git", "cd", "source", ".", "open", "ls", "cat",
         "mkdir", "dask"}
CAPS = {"--trials": 4, "--n": 4}
FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?P<info>[\w+-]*)")
NO_RUN = "<!-- example: no-run -->"


def blocks(text: str):
    """(language, code) of each fenced block, in order; ``no-run`` blocks left out."""
    out, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        prev = next((ln.strip() for ln in reversed(lines[:i]) if ln.strip()), "")
        fence, lang, body = m["fence"], m["info"].lower(), []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i][len(m["indent"]):] if lines[i].startswith(m["indent"]) else lines[i])
            i += 1
        i += 1
        # blocks marked ``<!-- test: ... -->`` belong to the plugin guide's own test
        # (tests/test_plugin_guide.py), which runs them with the plugin file in place
        if prev != NO_RUN and not prev.startswith("<!-- test:"):
            out.append((lang, "\n".join(body)))
    return out


def shell_commands(code: str):
    """Logical lines of a shell block: continuations joined, prompts removed."""
    joined = re.sub(r"\\\n", " ", code)
    for line in joined.splitlines():
        line = line.strip()
        if line.startswith("$ "):
            line = line[2:]
        if line and not line.startswith("#"):
            yield line


def _capped(argv: list[str]) -> list[str]:
    out = list(argv)
    for i, a in enumerate(out[:-1]):
        if a in CAPS:
            out[i + 1] = str(min(int(out[i + 1]), CAPS[a]))
    if len(out) > 1 and "report" in out and "--fig-trials" not in out and any(
            a == "report" for a in out[:3]):
        out += ["--fig-trials", "60"]
    return out


def _expand(word: str, cwd: Path) -> list[str]:
    if any(c in word for c in "*?["):
        hits = sorted(glob.glob(word, root_dir=cwd))
        assert hits, f"documented glob {word!r} matches nothing"
        return hits
    return [os.path.expandvars(word)]


def run_shell(code: str, cwd: Path, written: list[Path], monkeypatch, where: str):
    for line in shell_commands(code):
        for part in re.split(r"\s*&&\s*", line):
            words = shlex.split(part, comments=True)
            if not words:
                continue
            if words[0] == "export":
                for assign in words[1:]:
                    k, _, v = assign.partition("=")
                    monkeypatch.setenv(k, v)
                continue
            if words[0] != "dnapgen":
                assert words[0] in SETUP, f"{where}: cannot run documented command {part!r}"
                continue
            argv = [w for word in words[1:] for w in _expand(word, cwd)]
            argv = _capped(argv)
            for i, a in enumerate(argv[:-1]):
                if a == "--plugins-dir":  # the documented plugin files, in the named dir
                    d = cwd / argv[i + 1]
                    d.mkdir(parents=True, exist_ok=True)
                    for f in written:
                        shutil.copy(f, d / f.name)
                if a == "--out":  # the documented output's parent exists in a checkout
                    (cwd / argv[i + 1]).parent.mkdir(parents=True, exist_ok=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                rc = main(argv)
            assert rc == 0, f"{where}: `{part}` exited {rc}"


@pytest.mark.slow
@pytest.mark.parametrize("doc", DOCS, ids=[str(d.relative_to(ROOT)) for d in DOCS])
def test_examples_run(doc, tmp_path, monkeypatch):
    found = blocks(doc.read_text())
    runnable = [(lang, code) for lang, code in found if lang in SHELLS | {"python", "py"}]
    if not runnable:
        pytest.skip(f"{doc.name} has no runnable examples")
    (tmp_path / "dnapgen").mkdir()
    (tmp_path / "dnapgen" / "examples").symlink_to(ROOT / "dnapgen" / "examples")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DNAPGEN_PLUGINS_DIR", raising=False)
    monkeypatch.delenv("DNAPGEN_LOAD_PLUGINS", raising=False)
    namespace: dict = {"__name__": f"doc_{doc.stem}"}
    written: list[Path] = []
    for n, (lang, code) in enumerate(runnable):
        where = f"{doc.relative_to(ROOT)} block {n + 1}"
        if lang in ("python", "py"):
            first = code.lstrip().splitlines()[0] if code.strip() else ""
            m = re.match(r"#\s*([\w.-]+\.py)\b", first)
            if m:
                (tmp_path / m[1]).write_text(code)
                written.append(tmp_path / m[1])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                exec(compile(code, where, "exec"), namespace)
        else:
            run_shell(code, tmp_path, written, monkeypatch, where)


def test_discovery_finds_the_readme_examples():
    """The discovery itself: the README has Python and shell blocks, and they are found."""
    langs = [lang for lang, _ in blocks((ROOT / "README.md").read_text())]
    assert "python" in langs and any(lang in SHELLS for lang in langs)
    text = "x\n<!-- example: no-run -->\n```bash\ndnapgen nothing\n```\n```python\nx = 1\n```\n"
    assert blocks(text) == [("python", "x = 1")]
    assert list(shell_commands("$ dnapgen a \\\n  --b 1  # c\n# only a comment\n")) == \
        ["dnapgen a    --b 1  # c"]
    assert _capped(["generate", "--trials", "500", "--n", "2"]) == \
        ["generate", "--trials", "4", "--n", "2"]
