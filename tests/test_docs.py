"""The documentation holds together: every relative link in README.md and docs/ points at a file or folder of the
repository, and the README's quickstart installs the extras and runs the test command that CI (.ci/run) does.
Pure file reading: no install, no training."""

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TEST_COMMAND = ("python", "-m", "pytest")

# [text](target) and ![alt](target), with an optional "title"; and reference definitions: [name]: target
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.MULTILINE | re.DOTALL)
CODE_SPAN = re.compile(r"(`+).+?\1", re.DOTALL)


def prose(text):
    """The text outside code blocks and code spans, where a [x](y) is a link."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def links(page):
    text = prose(page.read_text())
    return INLINE_LINK.findall(text) + REFERENCE_LINK.findall(text)


def relative(target):
    """The path part of a link to this repository's files, or None for a web address, mail or a page's own anchor."""
    if re.match(r"[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith(("//", "#")):
        return None
    return target.split("#", 1)[0].split("?", 1)[0] or None


def test_the_pages_exist():
    assert (ROOT / "docs").is_dir()
    names = {p.name for p in PAGES}
    assert {"README.md", "speed.md", "long-runs.md", "sweeps.md", "batched.md", "tests.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_at_a_file_or_folder_that_exists(page):
    found = [t for t in map(relative, links(page)) if t]
    assert found, f"{page.name} links nowhere: is the link pattern still right?"
    broken = []
    for target in found:
        if target.startswith("/"):  # GitHub resolves these from the repository's root, not the page
            broken.append(f"{target} (absolute: write it relative to the page)")
            continue
        path = (page.parent / target).resolve()
        if not path.exists() or ROOT not in (path, *path.parents):
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)}: links to nothing in the repository: {broken}"


def test_the_link_pattern_reads_links_and_skips_code():
    text = "see [a](docs/a.md#x), ![b](img.png \"t\") and [c](https://x.org)\n`[d](no.md)`\n```\n[e](no.md)\n```\n[f]: g.md\n"
    found = INLINE_LINK.findall(prose(text)) + REFERENCE_LINK.findall(prose(text))
    assert found == ["docs/a.md#x", "img.png", "https://x.org", "g.md"], found
    assert [relative(t) for t in found] == ["docs/a.md", "img.png", None, "g.md"]


def shell_commands(lines):
    """Each `&&`-separated command of some shell lines, as argument lists (comments and continuations handled)."""
    joined = "\n".join(lines).replace("\\\n", " ")
    commands = []
    for line in joined.splitlines():
        words = shlex.split(line, comments=True)
        command = []
        for word in words + ["&&"]:
            if word in ("&&", ";", "||"):
                if command:
                    commands.append(command)
                command = []
            else:
                command.append(word)
    return commands


def quickstart_commands():
    readme = (ROOT / "README.md").read_text()
    section = re.search(r"^## Quickstart\n(.*?)(?=^## )", readme, re.MULTILINE | re.DOTALL)
    assert section, "README.md has no '## Quickstart' section"
    block = re.search(r"^```(?:bash|sh|shell)?\n(.*?)^```", section.group(1), re.MULTILINE | re.DOTALL)
    assert block, "the Quickstart section has no code block"
    return shell_commands(block.group(1).splitlines())


def ci_commands():
    return shell_commands((ROOT / ".ci" / "run").read_text().splitlines())


def installed_specs(commands):
    """What each `pip install` installs: its arguments that are neither options nor an option's value."""
    specs = []
    for words in commands:
        pip = [i for i in range(len(words) - 1) if words[i].endswith("pip") and words[i + 1] == "install"]
        if not pip:
            continue
        args, skip = words[pip[0] + 2:], False
        for arg in args:
            if skip:
                skip = False
            elif arg in ("-c", "--constraint", "-r", "--requirement", "-i", "--index-url", "--extra-index-url",
                         "--root-user-action", "-e", "--editable"):
                skip = arg not in ("-e", "--editable")  # an editable install's argument is still what it installs
            elif not arg.startswith("-"):
                specs.append(arg)
    return specs


def extras_of_this_project(specs):
    """The extras of the installs of this repository ('.' or '.[a,b]'), as sets."""
    return [set(filter(None, m.group(1).split(","))) if m.group(1) is not None else set()
            for m in (re.fullmatch(r"\.(?:\[([^\]]*)\])?", s) for s in specs) if m]


def suite_commands(commands):
    """The pytest commands among some shell commands: `python -m pytest ...` and `pytest ...`."""
    found = []
    for words in commands:
        if tuple(words[:3]) == TEST_COMMAND:
            found.append(words)
        elif words and words[0] == "pytest":
            found.append(["python", "-m", *words])
    return found


def test_the_quickstart_runs_the_tests_ci_runs():
    readme, ci = suite_commands(quickstart_commands()), suite_commands(ci_commands())
    assert len(ci) == 1, f".ci/run should run one test command, found {ci}"
    assert len(readme) == 1, f"the README's quickstart should show one test command, found {readme}"
    assert readme == ci, f"README quickstart: {shlex.join(readme[0])}; .ci/run: {shlex.join(ci[0])}"


def test_the_quickstart_installs_the_extras_ci_installs():
    readme = extras_of_this_project(installed_specs(quickstart_commands()))
    ci = extras_of_this_project(installed_specs(ci_commands()))
    assert ci, ".ci/run installs nothing of this repository"
    # the README's first command installs the package alone; the one before its test command, what CI installs
    assert set() in readme, "the README's quickstart should install the package alone ('pip install .') first"
    assert [e for e in readme if e] == ci, f"README quickstart installs extras {readme}; .ci/run {ci}"


def pip_installs(commands):
    """Each `pip install`'s words after `install`, less the options that change only what it prints."""
    quiet = {"-q", "--quiet", "--root-user-action=ignore"}
    return [[w for w in words[i + 2:] if w not in quiet] for words in commands
            for i in range(len(words) - 1) if words[i].endswith("pip") and words[i + 1] == "install"]


def test_ci_installs_nothing_the_quickstart_does_not():
    """What CI passes is what a user gets: no constraints file, pin or index of CI's own."""
    readme, ci = pip_installs(quickstart_commands()), pip_installs(ci_commands())
    assert ci and all(install in readme for install in ci), f".ci/run installs {ci}; the README {readme}"
    # nor through pip's environment (PIP_CONSTRAINT, PIP_INDEX_URL, PIP_CONFIG_FILE, ...): only its own quiet
    settings = set(re.findall(r"\bPIP_[A-Z_]+", (ROOT / ".ci" / "run").read_text()))
    assert settings <= {"PIP_DISABLE_PIP_VERSION_CHECK"}, settings


def test_nothing_points_outside_the_project():
    """A user's clone has nothing beside it (no shared folder, no developers' guide): no tracked file may cite them."""
    import subprocess

    if (ROOT / ".git").exists():
        files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                               check=True).stdout.split()
    else:  # a copy that is no checkout (an archive): its files, less what runs and installs leave
        skip = {"runs", "build", "dist", "__pycache__", ".pytest_cache", "wandb"}
        files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file() and not
                 skip & set(p.relative_to(ROOT).parts) and ".egg-info" not in str(p)]
    for name in files:
        path = ROOT / name
        if path.suffix in (".py", ".md", ".toml", ".txt", ".cfg", "") and path.is_file():
            text = path.read_text(errors="ignore")
            outside = [cited for cited in ("../" + "shared", "DEVELOPERS" + ".md") if cited in text]
            assert not outside, f"{name} cites {outside}"
