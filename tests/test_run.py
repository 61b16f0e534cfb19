"""Runs a researcher can trust (issue 6): the run directory, exact resume, faults, plots.

One tiny uninterrupted run (module fixture) is the reference; interrupted-and-resumed runs of
the same config must end in the same state and metric rows, bit for bit on CPU.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from PIL import Image

from rerl_jax import cli
from rerl_jax.checkpoint import Checkpointer
from rerl_jax.config import ConfigError
from rerl_jax.inspect_run import load_latest
from rerl_jax.memory import RegionMemory
from rerl_jax.progress import Progress, StopSignals
from rerl_jax.rundir import RunDir

CHUNKS = 12
TINY = ["--env", "point_nd", "--method", "rerl", "--env-kwargs", "episode_length=20",
        "--num-envs", "4", "--num-regions", "2", "--region-capacity", "8",
        "--total-env-steps", str(CHUNKS * 80), "--iterations-per-chunk", "1",
        "--batch-size", "8", "--updates-per-env-step", "0.02", "--eval-every-chunks", "2",
        "--ddpg.actor-hidden", "16", "--ddpg.critic-hidden", "16", "--checkpoint-every", "2"]
WALL_CLOCK = {"wall_clock", "steps_per_second"}  # differ between runs by nature


def train(*args: str) -> int:
    return cli.main(["train", *TINY, *args])


def comparable(rows):
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


def assert_same_rows(a, b):
    a, b = comparable(a), comparable(b)
    assert [sorted(r) for r in a] == [sorted(r) for r in b]
    for x, y in zip(a, b, strict=True):
        for k in x:
            assert np.array_equal(x[k], y[k], equal_nan=True), (x["chunk"], k, x[k], y[k])


def assert_same_state(path_a, path_b):
    _, a, host_a = load_latest(RunDir.open(path_a))
    _, b, host_b = load_latest(RunDir.open(path_b))
    assert host_a["chunk"] == host_b["chunk"] == CHUNKS
    leaves_a = jax.tree_util.tree_flatten_with_path(a)[0]
    leaves_b = jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b)
    for (where, x), y in zip(leaves_a, leaves_b, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), \
            jax.tree_util.keystr(where)


def assert_png(path):
    with Image.open(path) as image:
        assert image.width > 0 and image.height > 0
        lo, hi = zip(*image.convert("RGB").getextrema(), strict=True)
        assert lo != hi, f"{path} is a single colour"


@pytest.fixture(scope="module", autouse=True)
def compile_cache(tmp_path_factory):
    """A persistent XLA cache for this module: every run here compiles the same programs
    (each `make_train` makes fresh jitted closures, and the kill test is another process)."""
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    before = {name: getattr(jax.config, name) for name in names}
    cache = str(tmp_path_factory.mktemp("xla_cache"))
    _reset_compilation_cache()  # jax decides once per process whether the cache is used
    for name, value in zip(names, (cache, 0.0, 0), strict=True):
        jax.config.update(name, value)
    yield cache
    for name, value in before.items():
        jax.config.update(name, value)
    _reset_compilation_cache()  # let later test modules run as they would alone


def _reset_compilation_cache():
    try:
        from jax.experimental.compilation_cache import compilation_cache

        compilation_cache.reset_cache()
    except (ImportError, AttributeError):
        pass


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted tiny run: 12 chunks, checkpoints every 2."""
    path = tmp_path_factory.mktemp("ref") / "run"
    assert train("--run-dir", str(path)) == 0
    return path


def test_run_directory_contents(reference):
    meta = json.loads((reference / "config.json").read_text())
    assert meta["config"]["env"] == "point_nd" and meta["config"]["num_envs"] == 4
    prov = meta["provenance"]
    assert {"git_commit", "packages", "device", "command"} <= set(prov)
    assert prov["packages"]["jax"] == jax.__version__ and "--run-dir" in prov["command"]
    run = RunDir.open(reference)
    assert run.config().env_kwargs == ("episode_length=20",)
    rows = run.rows()
    assert [r["chunk"] for r in rows] == list(range(1, CHUNKS + 1))
    assert rows[-1]["env_steps"] == CHUNKS * 80
    for name in ("wall_clock", "steps_per_second", "success", "intrinsic_success",
                 "temperature", "region0/size", "region1/max_value"):
        assert name in rows[0], name
    assert "eval_success" in rows[1] and "eval_success" not in rows[0]
    assert any("loss" in name for name in rows[0])
    # The csv header grew to hold eval_success, first seen in row 2.
    lines = (reference / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert set(header) == set().union(*rows) and len(lines) == CHUNKS + 1
    assert any(f.stat().st_size > 0 for f in (reference / "tb").iterdir())
    steps = Checkpointer(reference / "checkpoints", read_only=True).all_steps()
    assert steps == [8, 10, 12]  # keep_checkpoints=3
    assert len(list((reference / "snapshots").glob("chunk_*.npz"))) == CHUNKS
    for name in ("learning_curve", "goals", "success_heatmap"):
        assert_png(reference / "plots" / f"{name}.png")


def test_sigterm_checkpoints_then_resume_is_exact(reference, tmp_path, monkeypatch, capsys):
    path = tmp_path / "run"
    log = RunDir.log

    def log_then_sigterm(self, row):
        log(self, row)
        if row["chunk"] == 5:  # the signal lands mid-loop, as from `kill` or a scheduler
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(RunDir, "log", log_then_sigterm)
    assert train("--run-dir", str(path)) == 143
    err = capsys.readouterr().err
    assert "stopped by SIGTERM after chunk 5/12" in err and f"--resume {path}" in err
    assert Checkpointer(path / "checkpoints", read_only=True).latest_step() == 5
    monkeypatch.setattr(RunDir, "log", log)
    assert cli.main(["train", "--resume", str(path), "--quiet"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("done:") and str(path) in out[0]
    assert_same_rows(RunDir.open(path).rows(), RunDir.open(reference).rows())
    assert_same_state(path, reference)


def test_kill_9_loses_only_unsaved_chunks_and_resumes_exactly(reference, tmp_path,
                                                               compile_cache):
    path = tmp_path / "run"
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": compile_cache,
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "rerl_jax", "train", *TINY,
                             "--run-dir", str(path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 600  # a cap: a cold compile on a loaded 2-core machine
        while not (path / "checkpoints" / "2").is_dir():  # orbax renames when complete
            assert proc.poll() is None and time.time() < deadline, "run ended too early"
            time.sleep(0.01)
        proc.send_signal(signal.SIGSTOP)  # freeze it, then kill -9
        proc.kill()
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    run = RunDir.open(path)  # readable as it is
    latest = Checkpointer(path / "checkpoints", read_only=True).latest_step()
    assert 2 <= latest < CHUNKS, latest
    assert len(run.rows()) >= latest
    assert cli.main(["train", "--resume", str(path), "--quiet"]) == 0
    assert_same_rows(RunDir.open(path).rows(), RunDir.open(reference).rows())
    assert_same_state(path, reference)


def test_truncate_drops_later_and_half_written_snapshots(reference, tmp_path):
    """A run killed while writing a snapshot leaves chunk_N.tmp.npz behind (seen once in CI's
    kill -9 test: the resume then failed parsing its name); resuming from chunk 8 keeps the
    snapshots of chunks 1..8 and the metrics rows up to 8, and drops that file."""
    path = tmp_path / "run"
    shutil.copytree(reference, path)
    (path / "snapshots" / "chunk_000011.tmp.npz").write_bytes(b"half a zip")
    run = RunDir.open(path)
    run.truncate(8)
    names = sorted(f.name for f in (path / "snapshots").iterdir())
    assert names == [f"chunk_{k:06d}.npz" for k in range(1, 9)]
    assert [r["chunk"] for r in run.rows()] == list(range(1, 9))
    run.close()


def test_nan_stops_with_the_quantity_and_iteration(tmp_path, capsys):
    path = tmp_path / "run"
    assert train("--run-dir", str(path), "--hp.ddpg.critic-lr", "1e30") == cli.EXIT_DIVERGED
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("error: training diverged: ")
    assert " at iteration " in err or " after iteration " in err
    assert "last good checkpoint" in err
    steps = Checkpointer(path / "checkpoints", read_only=True).all_steps()
    _, runner, host = load_latest(RunDir.open(path))
    assert host["chunk"] == max(steps) and len(RunDir.open(path).rows()) == host["chunk"]
    leaves = jax.tree.leaves(runner.learner)
    assert all(np.isfinite(np.asarray(x)).all() for x in leaves
               if np.issubdtype(np.asarray(x).dtype, np.floating))


def test_eval_play_plot_commands(reference, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")  # what play sets; undone for the tests after
    assert cli.main(["eval", str(reference)]) == 0
    out = capsys.readouterr().out
    assert "eval: " in out and "checkpoint of chunk 12" in out
    report = json.loads((reference / "eval.json").read_text())
    assert 0 <= report["success_rate"] <= 1 and len(report["success_per_goal"]) == 20
    assert_png(reference / "plots" / "eval_heatmap.png")
    play_png = tmp_path / "play.png"
    assert cli.main(["play", str(reference), "--goal=-3,0.5", "--goal", "2,0;4,-0.5",
                     "--out", str(play_png)]) == 0
    out = capsys.readouterr().out
    assert "play: 3 episodes" in out and ("play: video" in out or "play: no video:" in out)
    assert_png(play_png)
    compare = tmp_path / "compare.png"
    assert cli.main(["plot", str(reference), str(reference), "--out", str(compare)]) == 0
    assert "2 runs in 1 group(s)" in capsys.readouterr().out
    assert_png(compare)
    assert cli.main(["plot", str(reference)]) == 0
    assert_png(reference / "plots" / "learning_curve.png")


def test_a_run_directory_from_before_hparams_had_sections_still_loads(reference, tmp_path,
                                                                      capsys):
    """config.json written with the flat HParams names of before (hp.actor_lr, hp.beta, ...):
    the run reads back to the same config, and eval runs on it."""
    from rerl_jax.config import HPARAM_ALIASES  # noqa: PLC0415

    old = tmp_path / "old"
    shutil.copytree(reference, old)
    meta = json.loads((old / "config.json").read_text())
    nested = meta["config"]["hp"]
    flat = {name: value for name, value in nested.items() if not isinstance(value, dict)}
    for name, path in HPARAM_ALIASES.items():
        section, field = path.split(".")
        flat[name] = nested[section][field]
    meta["config"]["hp"] = flat
    (old / "config.json").write_text(json.dumps(meta))
    assert RunDir.open(old).config() == RunDir.open(reference).config()
    assert cli.main(["eval", str(old)]) == 0
    assert "checkpoint of chunk 12" in capsys.readouterr().out


def _bad_inputs(reference, tmp_path):
    """(argv, message) pairs; each must give exit 2, one line, and leave files untouched.

    The corrupt checkpoint (made here) is resumed in a fresh process instead
    (test_corrupt_checkpoint_is_one_line_in_a_fresh_process): orbax leaves failed reads behind in
    the process that tried, which only an exiting CLI can afford."""
    not_run = tmp_path / "not_a_run"
    not_run.mkdir()
    corrupt = tmp_path / "corrupt"
    shutil.copytree(reference, corrupt)
    for data in (corrupt / "checkpoints" / "12").rglob("*"):
        if data.is_file() and "METADATA" not in data.name and data.name != "metadata":
            data.write_bytes(b"garbage")
    missing = tmp_path / "missing"
    shutil.copytree(reference, missing)
    shutil.rmtree(missing / "checkpoints")
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    return [
        (["train", "--resume", str(not_run)], "is not a run directory (no config.json)"),
        (["train", "--resume", str(tmp_path / "nowhere")], "is not a run directory"),
        (["train", "--resume", str(reference), "--hp.ddpg.actor-lr", "0.5"],
         "flags conflict with its config.json (hp.ddpg.actor_lr: run has 0.001, flags give 0.5)"),
        (["train", "--resume", str(reference), "--env", "point_maze"], "env: run has"),
        (["train", "--resume", str(missing)], "has no checkpoints/"),
        (["train", *TINY, "--run-dir", str(blocker / "run")], "cannot write run directory"),
        (["train", *TINY, "--run-dir", str(reference)], "is not empty"),
        (["train", *TINY, "--checkpoint-every", "0"], "checkpoint-every must be an integer"),
        (["eval", str(not_run)], "is not a run directory"),
        (["eval", str(missing)], "no checkpoints in"),
        (["play", str(reference), "--goal", "1,2,3"], "must have 2 finite coordinates"),
        (["play", str(reference), "--goal", "a,b"], "is not numbers"),
        (["plot", str(not_run)], "is not a run directory"),
    ]


def _tree_fingerprint(path: Path) -> dict:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


def test_bad_inputs_one_line_exit_2_nothing_changed(reference, tmp_path, capsys):
    cases = _bad_inputs(reference, tmp_path)
    before = {p: _tree_fingerprint(p) for p in (reference, tmp_path / "corrupt")}
    for argv, message in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith("error: ") and message in err, (argv, err)
    for path, files in before.items():
        assert _tree_fingerprint(path) == files, f"{path} changed"
    assert not (tmp_path / "nowhere").exists()


def test_corrupt_checkpoint_is_one_line_in_a_fresh_process(reference, tmp_path):
    """What a user sees: the whole stderr of a resume from a corrupt checkpoint is the error
    line (orbax's abandoned reads used to print a late 'Event loop is closed' traceback)."""
    _bad_inputs(reference, tmp_path)  # builds tmp_path / "corrupt"
    for _ in range(3):  # the late traceback came in about one run of three
        env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
        proc = subprocess.run(
            [sys.executable, "-W", "ignore", "-m", "rerl_jax", "train", "--resume",
             str(tmp_path / "corrupt"), "--quiet"],
            capture_output=True, text=True, timeout=600, env=env)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert lines[0].startswith("error: checkpoint "), proc.stderr
        assert "is unreadable or does not match" in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr and "exception" not in proc.stderr, proc.stderr
        assert "warp" not in proc.stdout, proc.stdout


def test_abandoned_future_records_are_dropped_and_others_kept():
    """The late asyncio records of a failed restore are dropped whatever the future's class
    (a `_GatheringFuture` one once reached a user's stderr); other asyncio records pass."""
    import logging

    from rerl_jax.checkpoint import _ignore_late_event_loop_errors

    _ignore_late_event_loop_errors()
    logger = logging.getLogger("asyncio")

    def passes(message):
        return logger.filter(logging.LogRecord("asyncio", logging.ERROR, "", 0, message,
                                               None, None))

    assert not passes("_GatheringFuture exception was never retrieved\nfuture: <...>")
    assert not passes("Future exception was never retrieved")
    assert not passes("Task was destroyed but it is pending!")
    assert passes("Executing <Task ...> took 0.2 seconds")


def test_failed_setup_leaves_no_run_directory(tmp_path, monkeypatch, capsys):
    def disk_full(self, step, state, host):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Checkpointer, "save", disk_full)
    path = tmp_path / "run"
    assert train("--run-dir", str(path)) == 2
    assert "cannot write checkpoints" in capsys.readouterr().err
    assert not path.exists()


class FakeTerminal:
    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, text):
        self.text += text

    def flush(self):
        pass


def test_progress_bar_on_a_terminal_plain_lines_otherwise(capsys):
    term = FakeTerminal()
    bar = Progress(4, 100, stream=term)
    for chunk in (1, 2):
        bar.chunk_done(chunk, {"chunk": chunk, "env_steps": 100 * chunk, "success": 0.5,
                               "eval_success": 0.25, "critic_loss": 1.0}, 0.1)
    bar.close()
    assert "env steps" in term.text and "eval 0.250" in term.text and "steps/s" in term.text
    plain = Progress(4, 100)  # capsys: not a terminal
    plain.chunk_done(1, {"chunk": 1, "env_steps": 100, "success": 0.5, "policy_loss": 2.0}, 1)
    out = capsys.readouterr().out
    assert out.startswith("[1/4] steps 100 |") and "policy_loss 2" in out
    # An ant's eval whose episodes fell before reaching g*: the share is said beside the
    # success; a point env's (0 falls) and a chunk without eval say nothing of falls.
    ant = Progress(4, 100)
    ant.chunk_done(1, {"chunk": 1, "env_steps": 100, "eval_success": 0.6,
                       "eval_fell_before_success": 0.375}, 1)
    ant.chunk_done(2, {"chunk": 2, "env_steps": 200, "eval_success": 0.7,
                       "eval_fell_before_success": 0.0}, 1)
    first, second = capsys.readouterr().out.strip().splitlines()
    assert "eval 0.600 (falls before g* 0.38)" in first
    assert "eval 0.700 |" in second and "falls" not in second
    quiet = Progress(4, 100, quiet=True)
    quiet.chunk_done(1, {"chunk": 1, "env_steps": 100}, 1)
    quiet.say("hidden")
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_first_signal_requests_a_stop_second_stops_at_once(sig, code):
    with StopSignals() as stop:
        os.kill(os.getpid(), sig)
        time.sleep(0.01)  # the handler runs between bytecodes
        assert stop.requested == sig and stop.exit_code == code
        with pytest.raises(KeyboardInterrupt if sig == signal.SIGINT else SystemExit):
            os.kill(os.getpid(), sig)
            time.sleep(0.01)
    assert signal.getsignal(sig) != stop._handle  # handlers restored


def test_a_checkpoint_without_the_leaves_added_since_loads_with_them_filled_in(tmp_path):
    """A run directory written before `RegionMemory.restarted` existed (session 24) still
    loads (`checkpoint.ADDED_LEAVES`): the leaf comes back as such a run had it, all False.
    A checkpoint that lacks any other leaf is still refused in one line."""
    @struct.dataclass
    class Runner:
        memory: RegionMemory
        key: jax.Array

    memory = RegionMemory.create(2, 3, 4, 5, 2, 2)
    memory = memory.replace(obs=memory.obs + 1.5, restarted=~memory.restarted)
    runner = Runner(memory=memory, key=jax.random.PRNGKey(7))
    older = flax.serialization.to_state_dict(runner)
    del older["memory"]["restarted"]  # what a run of session 23 wrote
    ckpt = Checkpointer(tmp_path / "old")
    ckpt.save(3, older, {"chunk": 3})
    restored, host = ckpt.restore(runner)
    assert host == {"chunk": 3}
    assert not np.asarray(restored.memory.restarted).any()
    np.testing.assert_array_equal(restored.memory.obs, memory.obs)
    np.testing.assert_array_equal(restored.key, runner.key)
    broken = flax.serialization.to_state_dict(runner)
    del broken["memory"]["restarted"], broken["memory"]["values"]
    other = Checkpointer(tmp_path / "broken")
    other.save(1, broken, {"chunk": 1})
    with pytest.raises(ConfigError, match="does not match this run's config"):
        other.restore(runner)


def test_a_checkpoint_lacking_any_subset_of_the_added_leaves_loads(tmp_path):
    """A PPO run of sessions 24-37 has `RegionMemory.restarted` but not `PPOState.lr_scale`
    (session 38), one of before session 24 neither: each loads, the missing leaves filled in
    (lr_scale 1, the fixed rate), the saved ones kept as saved."""
    @struct.dataclass
    class Learner:
        params: jax.Array
        lr_scale: jax.Array

    @struct.dataclass
    class Runner:
        learner: Learner
        memory: RegionMemory

    memory = RegionMemory.create(2, 3, 4, 5, 2, 2)
    memory = memory.replace(restarted=~memory.restarted)  # all True: not the fill's False
    runner = Runner(learner=Learner(params=jnp.arange(3.0), lr_scale=jnp.full((2,), 0.25)),
                    memory=memory)
    for missing in ([("learner", "lr_scale")],
                    [("learner", "lr_scale"), ("memory", "restarted")]):
        older = flax.serialization.to_state_dict(runner)
        for parent, leaf in missing:
            del older[parent][leaf]
        ckpt = Checkpointer(tmp_path / "-".join(leaf for _, leaf in missing))
        ckpt.save(1, older, {"chunk": 1})
        restored, _ = ckpt.restore(runner)
        np.testing.assert_array_equal(restored.learner.lr_scale, np.ones(2, np.float32))
        np.testing.assert_array_equal(restored.learner.params, runner.learner.params)
        kept = ("memory", "restarted") not in missing
        assert bool(np.asarray(restored.memory.restarted).all()) == kept
