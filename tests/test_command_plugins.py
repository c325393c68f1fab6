"""Plugin sub-commands (``featrecon_register_commands``) through real entry points, end to end."""
import os
import subprocess
import sys

import pytest

from fake_distribution import fake_distribution as _fake_distribution

TRAIN_HELP = "train the depth and VO networks (Baseline / Temporal / + any feature loss)"  # featrecon.cli.train.HELP


HELLO = """
    from featrecon import hookimpl
    from featrecon.errors import ConfigError

    class Hello:
        HELP = "write a greeting to a file"

        def add_arguments(self, p):
            p.add_argument("--name", required=True)
            p.add_argument("--out", required=True)

        def run(self, args):
            with open(args.out, "w") as f:
                f.write(f"hello, {args.name}\\n")
                f.write("overrides: " + ",".join(args.overrides) + "\\n")
            return 0

    class Oops:
        HELP = "always fails with a config error"

        def add_arguments(self, p):
            pass

        def run(self, args):
            raise ConfigError("bad.key: expected ...")

    @hookimpl
    def featrecon_register_commands(registry):
        registry.add("hello", Hello, help=Hello.HELP)
        registry.add("oops", Oops)  # no help= metadata: `featrecon plugins` reads Oops.HELP
"""

CLASH = """
    from featrecon import hookimpl

    class FakeTrain:
        HELP = "not the real train"
        def add_arguments(self, p):
            p.add_argument("--fake-only")
        def run(self, args):
            return 0

    class NoRun:
        HELP = "has no run"
        def add_arguments(self, p):
            pass

    class DebugClash:
        HELP = "adds an option every command already has"
        def add_arguments(self, p):
            p.add_argument("--debug")
        def run(self, args):
            return 0

    def exploding_factory():
        raise RuntimeError("factory exploded")

    @hookimpl
    def featrecon_register_commands(registry):
        registry.add("train", FakeTrain)
        registry.add("exploding", exploding_factory)
        registry.add("norun", NoRun)
        registry.add("debugclash", DebugClash)
"""


def _env(tmp_path, *dists):
    for dist, eps, modules in dists:
        _fake_distribution(tmp_path, dist, "0.1", eps, modules)
    env = dict(os.environ, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("FEATRECON_DISABLE_PLUGIN_AUTOLOAD", None)
    return env


HELLO_DIST = ("featrecon_hello", {"hello": "hello_plugin"}, {"hello_plugin": HELLO})
CLASH_DIST = ("featrecon_clash", {"clash": "clash_plugin"}, {"clash_plugin": CLASH})


@pytest.fixture
def hello_env(tmp_path):
    return _env(tmp_path, HELLO_DIST)


@pytest.fixture
def clash_env(tmp_path):
    return _env(tmp_path, HELLO_DIST, CLASH_DIST)


def _run(args, env):
    return subprocess.run([sys.executable, "-m", "featrecon", *args], env=env, capture_output=True, text=True)


@pytest.mark.slow
def test_help_lists_plugin_command(hello_env):
    r = _run(["--help"], hello_env)
    assert r.returncode == 0, r.stderr
    listed = [ln.split(None, 1) for ln in r.stdout.splitlines() if ln.strip().startswith("hello ")]
    assert listed and listed[0][1].strip() == "write a greeting to a file"
    assert "warning" not in r.stderr


@pytest.mark.slow
def test_plugin_command_runs_with_common_options(hello_env, tmp_path):
    out = tmp_path / "greeting.txt"
    r = _run(["hello", "--name", "X", "--out", str(out), "--set", "train.steps=3"], hello_env)
    assert r.returncode == 0, r.stderr
    assert out.read_text() == "hello, X\noverrides: train.steps=3\n"
    r = _run(["hello", "--help"], hello_env)
    assert r.returncode == 0
    assert all(opt in r.stdout for opt in ("--name", "--out", "--set", "--debug"))


@pytest.mark.slow
def test_plugins_lists_command_with_distribution(hello_env):
    r = _run(["plugins"], hello_env)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = {ln.split()[0]: ln for ln in r.stdout.splitlines() if ln.strip()}
    assert rows["command"].split() == ["command", "distribution", "description"]
    assert rows["hello"].split(None, 2) == ["hello", "featrecon_hello", "write a greeting to a file"]
    assert rows["oops"].split(None, 2) == ["oops", "featrecon_hello", "always fails with a config error"]
    assert "rgb" in rows  # the features are still listed


@pytest.mark.slow
def test_user_error_in_plugin_command_is_one_line(hello_env):
    r = _run(["oops"], hello_env)
    assert r.returncode == 2
    assert r.stderr.splitlines() == ["error: bad.key: expected ..."]
    r = _run(["oops", "--debug"], hello_env)  # --debug shows the traceback, like for built-ins
    assert r.returncode == 1 and "Traceback" in r.stderr and "ConfigError: bad.key: expected ..." in r.stderr


@pytest.mark.slow
def test_bad_plugin_commands_warn_once_and_are_skipped(clash_env, tmp_path):
    r = _run(["train", "--help"], clash_env)
    assert r.returncode == 0, r.stderr
    assert TRAIN_HELP in " ".join(r.stdout.split()) and "--fake-only" not in r.stdout  # the built-in train
    warnings = r.stderr.splitlines()
    assert len(warnings) == 4, r.stderr
    assert sum(ln.startswith("warning: plugin command train (featrecon_clash): ") for ln in warnings) == 1
    assert any(ln.startswith("warning: plugin command exploding (featrecon_clash): ") and "factory exploded" in ln
               for ln in warnings)
    assert any(ln.startswith("warning: plugin command norun (featrecon_clash): ") and "run" in ln
               for ln in warnings)
    assert any(ln.startswith("warning: plugin command debugclash (featrecon_clash): ") and "--debug" in ln
               for ln in warnings)

    r = _run(["--help"], clash_env)
    assert r.returncode == 0
    names = {ln.split()[0] for ln in r.stdout.splitlines() if ln.startswith("    ")}
    assert "hello" in names and not names & {"exploding", "norun", "debugclash"}

    out = tmp_path / "g.txt"  # the good plugin's command still works next to the broken ones
    r = _run(["hello", "--name", "Y", "--out", str(out)], clash_env)
    assert r.returncode == 0 and out.read_text().startswith("hello, Y\n")

    r = _run(["plugins"], clash_env)
    assert r.returncode == 1  # a skipped command is worth a non-zero status, like a failed plugin
    rows = {ln.split()[0]: ln for ln in r.stdout.splitlines() if ln.strip()}
    for name in ("train", "exploding", "norun"):
        assert rows[name].split()[1:3] == ["featrecon_clash", "(skipped:"], rows[name]
    assert rows["hello"].split(None, 2)[1:] == ["featrecon_hello", "write a greeting to a file"]
