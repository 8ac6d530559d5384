"""The README is the user's manual: its commands run, and its tables and links name what exists.

- every fenced ``bash``/``sh`` and ``python`` block runs (in README order, in one scratch
  directory, with the checkout's ``tas`` and this interpreter); a block tagged ``long`` (the
  network, a running service, the user's own files, or minutes) is not run;
- the command-line table names exactly the subcommands ``tas --help`` lists;
- the settings table names exactly the variables ``service.settings.Settings`` reads, with
  their defaults;
- every relative link points at a file, and every anchor at a heading (GitHub's slugs);
- the results table is one block between ``<!-- results -->`` and ``<!-- /results -->``, and
  each of its figures is one of docs/results.md.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel, SecretStr

from service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.M | re.S)
SHELLS = {"bash", "sh"}
RUN = SHELLS | {"python"}
NOT_RUN = "long"  # the one tag that keeps a block from running
BLOCK_TIMEOUT_S = 120


@dataclass(frozen=True)
class Block:
    """One fenced code block: its info string split into language and tags."""

    line: int  # of the opening fence, 1-based
    lang: str
    tags: tuple[str, ...]
    code: str


def fenced_blocks(text: str) -> list[Block]:
    out = []
    for m in FENCE.finditer(text):
        words = m.group(1).split()
        lang, tags = (words[0], tuple(words[1:])) if words else ("", ())
        out.append(Block(text.count("\n", 0, m.start()) + 1, lang, tags, m.group(2)))
    return out


def section(text: str, title: str) -> str:
    """The text of the ``## title`` section, up to the next heading of level 2."""
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert m is not None, f"README.md has no section '## {title}'"
    return m.group(1)


def readme() -> str:
    return README.read_text(encoding="utf-8")


# ---- (a) the shell blocks run


def test_every_shell_and_python_block_is_run_or_tagged() -> None:
    for b in fenced_blocks(readme()):
        if b.lang in RUN:
            assert b.tags in ((), (NOT_RUN,)), f"README.md:{b.line}: unknown tags {b.tags}"


def _tas_shim(bin_dir: Path) -> None:
    """``tas`` on PATH runs this checkout's CLI with this interpreter, whatever is installed."""
    shim = bin_dir / "tas"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m tas.cli "$@"\n', encoding="utf-8")
    shim.chmod(0o755)


RUNNERS = {
    "bash": ["bash", "-euo", "pipefail", "-c"],
    "sh": ["sh", "-e", "-c"],
    "python": [sys.executable, "-c"],
}


@pytest.mark.sumo
def test_the_readme_commands_run(tmp_path: Path) -> None:
    runnable = [b for b in fenced_blocks(readme()) if b.lang in RUN and not b.tags]
    assert runnable, "README.md: no runnable bash block"
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    _tas_shim(bin_dir)
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TAS_")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    assert any(b.lang == "python" for b in runnable), "README.md: no runnable python block"
    for b in runnable:
        out = subprocess.run(
            [*RUNNERS[b.lang], b.code],
            cwd=work,
            env=env,
            capture_output=True,
            text=True,
            timeout=BLOCK_TIMEOUT_S,
        )
        where = f"README.md:{b.line}: exit {out.returncode}\n{out.stdout[-2000:]}\n{out.stderr}"
        assert out.returncode == 0, where
        assert "Traceback" not in out.stderr, where


# ---- (b) the command-line table


def _help_subcommands() -> set[str]:
    """The subcommands ``tas --help`` lists (argparse indents them by four spaces)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-m", "tas.cli", "--help"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return set(re.findall(r"^ {4}([a-z][a-z-]*)(?:\s|$)", out.stdout, re.M))


def test_the_cli_table_names_exactly_the_subcommands() -> None:
    table = section(readme(), "Command line")
    listed = re.findall(r"^\| `tas ([a-z][a-z-]*)` \|", table, re.M)
    assert len(listed) == len(set(listed)), listed
    assert set(listed) == _help_subcommands()


# ---- (c) the settings table


def env_fields(model: type[BaseModel], prefix: str, delimiter: str) -> dict[str, Any]:
    """Environment variable -> default of every leaf field, as pydantic-settings reads them."""
    out: dict[str, Any] = {}
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out |= env_fields(ann, f"{prefix}{name}{delimiter}", delimiter)
        else:
            out[f"{prefix}{name}".upper()] = field.get_default(call_default_factory=True)
    return out


def settings_variables() -> dict[str, Any]:
    cfg = Settings.model_config
    prefix, delimiter = cfg.get("env_prefix") or "", cfg.get("env_nested_delimiter")
    assert prefix and delimiter, "Settings reads no prefixed, nested variables"
    return env_fields(Settings, prefix, delimiter)


def shown(default: Any) -> str:
    """A default as the README's table writes it."""
    if default is None or isinstance(default, SecretStr):
        return "unset"
    if isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, float) and default.is_integer():
        return str(int(default))
    return str(default)


def _settings_rows() -> dict[str, str]:
    rows = re.findall(r"^\| `(TAS_[A-Z0-9_]+)` \| ([^|]*) \|", section(readme(), "Settings"), re.M)
    names = [name for name, _ in rows]
    assert len(names) == len(set(names)), names
    return {name: default.strip() for name, default in rows}


def test_the_settings_table_names_exactly_the_variables_read() -> None:
    assert set(_settings_rows()) == set(settings_variables())


def test_the_settings_table_gives_each_default() -> None:
    rows = _settings_rows()
    wrong = {
        var: (rows[var], shown(default))
        for var, default in settings_variables().items()
        if var in rows and rows[var].split(" ")[0] != shown(default)
    }
    assert not wrong, wrong


# ---- (d) links


def github_slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip())  # a link: its text
    return re.sub(r"[^\w\- ]", "", text.lower()).replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    """Every heading's anchor (repeats get -1, -2, ...), code blocks left out."""
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6} +(.+?) *#*$", FENCE.sub("", markdown), re.M):
        slug = github_slug(m.group(1))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def relative_links(markdown: str) -> list[str]:
    targets = re.findall(r"\]\(([^)\s]+)(?: \"[^\"]*\")?\)", FENCE.sub("", markdown))
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t)]


def test_every_relative_link_points_at_a_file_and_heading() -> None:
    text = readme()
    links = relative_links(text)
    assert links, "README.md: no relative link found"
    broken = []
    for link in links:
        path, _, anchor = link.partition("#")
        target = (README.parent / path) if path else README
        if not target.exists():
            broken.append(f"{link}: no such file")
        elif anchor and anchor not in anchors(target.read_text(encoding="utf-8")):
            broken.append(f"{link}: no heading with this anchor in {path or 'README.md'}")
    assert not broken, broken


# ---- the results block


def test_the_results_table_is_one_block_of_docs_results_figures() -> None:
    text = readme()
    assert text.count("<!-- results -->") == 1 and text.count("<!-- /results -->") == 1
    block = text.split("<!-- results -->")[1].split("<!-- /results -->")[0]
    assert re.search(r"^\|.*\|$", block, re.M), "the results block holds no table"
    results = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    figures = set(re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])", block))
    missing = sorted(
        f for f in figures if not re.search(rf"(?<![\d.]){re.escape(f)}(?!\d)", results)
    )
    assert not missing, f"figures of the README's results not in docs/results.md: {missing}"
