"""README and docs/: short README, every page reachable and opening with its purpose, links
that resolve, and every command in a shell block checked: the project's own commands parse with
the project's parsers, and every ``--spg_*`` flag of an upstream command is a real flag with a
valid value (preset names, odd kernels, intervals) as the patched parsers would take it.
"""

import glob
import os
import re
import shlex

import pytest

import spg_core

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, "README.md")
DOCS = sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
PAGES = [README] + DOCS
IDS = [os.path.relpath(p, ROOT) for p in PAGES]
UPSTREAMS = ("mdm", "gmd", "omnicontrol", "motionclr", "condmdi", "priormdm")
UPSTREAMS += ("motiondiffuse",)


def _text(path: str) -> str:
    with open(path, encoding="utf-8") as f:
        return f.read()


def _blocks(text: str, lang: str):
    """The code blocks of a language in a markdown text."""
    return re.findall(r"```%s\n(.*?)```" % lang, text, re.S)


# The console scripts of pyproject.toml and the modules they run.
SCRIPTS = {"spg-verify": "spg_motion.verify", "spg-patch": "spg_motion.patches"}


def commands(text: str):
    """The `python -m MODULE ...` (and console script) commands of the bash blocks, as argument lists."""
    out = []
    for block in _blocks(text, "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #", 1)[0].strip()
            if line.startswith("#"):
                continue
            for part in re.split(r"&&|;", line):
                words = shlex.split(part.strip()) if part.strip() else []
                while words and "=" in words[0] and not words[0].startswith("-"):
                    words = words[1:]  # VAR=value prefixes
                if words[:2] == ["python", "-m"] and len(words) > 2:
                    out.append(words[2:])
                elif words and words[0] in SCRIPTS:
                    out.append([SCRIPTS[words[0]]] + words[1:])
    return out


def test_readme_is_short_and_links_every_page():
    text = _text(README)
    assert len(text.splitlines()) <= 250
    for page in DOCS:
        assert "(docs/%s)" % os.path.basename(page) in text, page
    for name in UPSTREAMS:
        assert os.path.join(ROOT, "docs", name + ".md") in DOCS, name
    for name in ("verification", "performance", "testbed"):
        assert os.path.join(ROOT, "docs", name + ".md") in DOCS, name


@pytest.mark.parametrize("path", DOCS, ids=IDS[1:])
def test_each_page_opens_with_what_it_is_for(path):
    lines = [l for l in _text(path).splitlines() if l.strip()]
    assert lines[0].startswith("# "), path
    assert lines[1].startswith("What this page is for"), path


@pytest.mark.parametrize("path", PAGES, ids=IDS)
def test_relative_links_resolve(path):
    text = re.sub(r"```.*?```", "", _text(path), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        file = target.split("#", 1)[0]
        assert os.path.exists(os.path.join(os.path.dirname(path), file)), (path, target)


def _project_parsers():
    from spg_motion.patches import preflight, refresh
    from spg_motion.reproduce import __main__ as reproduce_main
    from spg_motion.testbed import evaluate, train
    from spg_motion.verify import __main__ as verify_main
    from spg_motion.verify import bench

    return {
        "spg_motion.verify": verify_main.parser().parse_args,
        "spg_motion.verify.bench": bench._parse,
        "spg_motion.patches": preflight.parser().parse_args,
        "spg_motion.patches.refresh": refresh.parser().parse_args,
        "spg_motion.reproduce": reproduce_main.parser().parse_args,
        "spg_motion.testbed.train": train.parser().parse_args,
        "spg_motion.testbed.evaluate": evaluate.parser().parse_args,
    }


SPG_FLAGS = {"--spg_scale", "--spg_kernel", "--spg_start", "--spg_stop", "--spg_preset"}
SPG_FLAGS |= {"--spg_traj_scale", "--spg_traj_kernel"}  # GMD's trajectory model
SPG_FLAGS |= {"--spg_noise", "--icg_scale", "--icg_preset", "--sg_scale", "--sg_shift"}
SPG_FLAGS |= {"--sg_preset"}  # the comparison patch's flags


def _flag(arg: str) -> bool:
    return arg.startswith(("--spg", "--icg", "--sg_"))


def _spg_settings(args):
    """{flag: value} of the --spg_* flags of an upstream command (ValueError on an unknown one)."""
    out, i = {}, 0
    while i < len(args):
        a = args[i]
        if _flag(a):
            name, eq, value = a.partition("=")
            if name not in SPG_FLAGS:
                raise ValueError("unknown SPG or comparison flag %s" % name)
            if not eq:
                i += 1
                value = args[i]
            out[name] = value
        i += 1
    return out


def check_spg_flags(args) -> None:
    """The --spg_* (and --icg_*, --sg_*) flags of one upstream command as its patched parsers take them (ValueError if not)."""
    from spg_motion import compare

    s = _spg_settings(args)
    scale, kernel = spg_core.resolve(
        s.get("--spg_preset"),
        float(s["--spg_scale"]) if "--spg_scale" in s else None,
        int(s["--spg_kernel"]) if "--spg_kernel" in s else None,
    )
    start, stop = float(s.get("--spg_start", 0.0)), float(s.get("--spg_stop", 1.0))
    spg_core.check(scale, kernel, start, stop, prefix="--spg_")
    spg_core.check(
        float(s.get("--spg_traj_scale", 0.0)),
        int(s.get("--spg_traj_kernel", 5)),
        prefix="--spg_traj_",
    )
    num = lambda k, f: f(s[k]) if k in s else None  # noqa: E731
    icg, sg, shift = compare.resolve(
        s.get("--icg_preset"),
        s.get("--sg_preset"),
        num("--icg_scale", float),
        num("--sg_scale", float),
        num("--sg_shift", int),
    )
    compare.check(scale, icg, sg, shift, s.get("--spg_noise", "fresh"), prefix="--")


@pytest.mark.parametrize("path", PAGES, ids=IDS)
def test_every_command_parses(path):
    parsers = _project_parsers()
    cmds = commands(_text(path))
    for args in cmds:
        module, rest = args[0], args[1:]
        if module in parsers:
            parsers[module](rest)  # SystemExit on a bad flag fails the test
        else:
            check_spg_flags(rest)


def test_the_docs_have_commands():
    found = {os.path.basename(p): commands(_text(p)) for p in PAGES}
    for name in UPSTREAMS:
        spg = [c for c in found[name + ".md"] if any(a.startswith("--spg") for a in c)]
        assert len(spg) >= 2, name  # sampling and evaluation commands with SPG flags
    assert any(c[0] == "spg_motion.patches" for c in found["README.md"])
    assert any(c[0] == "spg_motion.testbed.evaluate" for c in found["testbed.md"])


def test_the_checker_catches_bad_commands():
    bad = [
        ["--spg_preset", "mdm-humanml"],
        ["--spg_kernel", "4"],
        ["--spg_start", "0.8", "--spg_stop", "0.2"],
        ["--spg_scael", "0.2"],
        ["--spg_traj_kernel", "2"],
        ["--icg_scale", "0.5", "--spg_preset", "gmd"],
        ["--sg_scale", "0.3"],
        ["--sg_preset", "mdm-humanml"],
        ["--icg_preset", "mdm-unconstrained"],  # Table 7 has no ICG for it
        ["--spg_noise", "sag"],
    ]
    for args in bad:
        with pytest.raises(ValueError):
            check_spg_flags(args)
    check_spg_flags(["--spg_preset", "gmd", "--spg_kernel", "5", "--spg_stop", "0.5"])
    check_spg_flags(["--sg_preset", "mdm-a2m", "--sg_shift", "20"])
    text = "```bash\nA=1 python -m spg_motion.testbed.evaluate --quick \\\n  --threads 1  # c\n```\n"
    assert commands(text) == [
        ["spg_motion.testbed.evaluate", "--quick", "--threads", "1"]
    ]
    with pytest.raises(SystemExit):
        _project_parsers()["spg_motion.testbed.evaluate"](["--seeds", "x"])
