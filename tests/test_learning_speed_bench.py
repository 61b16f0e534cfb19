"""Smoke test (CPU) of experiments/bench/learning_speed.py: a tiny point_nd variant, 2 seeds as
one sweep (her: the quickest to compile), evaluated after every chunk for 6 s; its outputs, and
bad input as one line and exit code 2."""

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tests.scripts import load_script

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # CPU: donation, tiny memory

ROOT = Path(__file__).resolve().parents[1]
TINY = {"region_capacity": 8, "num_regions": 2, "batch_size": 16,
        "total_env_steps": 3200, "iterations_per_chunk": 1,
        "ddpg": {"actor_hidden": [32], "critic_hidden": [32]}}


def load_bench():
    return load_script(ROOT / "experiments" / "bench" / "learning_speed.py", "learning_speed")


@pytest.fixture(scope="module")
def bench():
    return load_bench()


def test_tiny_run_writes_curves_and_continues_from_its_state(bench, tmp_path, capsys):
    """A 6 s run's outputs; then, from its --state, a second invocation goes on to 12 s: the
    curve, env steps and clock continue where the first stopped."""
    out, state = tmp_path / "out", tmp_path / "state"
    flags = ["--env", "point_nd", "--method", "her", "--seeds", "2", "--num-envs", "8",
             "--eval-every-s", "0", "--variants", "", "--variant-json",
             f"tiny={json.dumps(TINY)}", "--state", str(state)]
    code = bench.main([*flags, "--minutes", "0.1", "--out", str(out), "--save-learner"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "[tiny] eval   1 |" in printed  # eval lines as it goes
    assert "| tiny | her | cpu | 2 |" in printed  # the final table

    data = json.loads((out / "learning_speed.json").read_text())
    assert data["jax"] and data["jaxlib"] and data["device_kind"] == "cpu"
    (result,) = data["variants"]
    assert result["name"] == "tiny" and result["complete"] and result["seeds"] == [0, 1]
    assert result["config"]["num_envs"] == 8 and result["config"]["region_capacity"] == 8
    curve = result["curve"]
    assert len(curve) >= 3  # t = 0, then after every chunk
    walls = [p["wall_s"] for p in curve]
    steps = [p["env_steps"] for p in curve]
    assert all(a < b for a, b in zip(walls, walls[1:], strict=False))
    assert steps[0] == 0 and all(a < b for a, b in zip(steps, steps[1:], strict=False))
    assert all(len(p["success"]) == 2 and all(0 <= s <= 1 for s in p["success"]) for p in curve)
    # Trained until the budget was spent: the loop stops at the first check past 6 s, which
    # comes after the last eval's clock reading, so that reading is within one chunk of it.
    assert walls[-1] + max(b - a for a, b in zip(walls, walls[1:], strict=False)) >= 6
    assert result["env_steps_per_seed"] == steps[-1] and result["env_steps_per_s"] > 0
    assert result["success_at_min"] == {"10": None, "30": None}  # beyond a 6 s budget
    window = result["last_window"]  # a 6 s run lies inside its last 2 minutes: every eval
    assert window["evals"] == len(curve) and len(window["per_seed"]) == 2
    assert "evals) |" in printed  # the table's last-2-minutes cell
    assert 0 < result["eval_share"] < 1 and result["compile_s"] > 0

    with open(out / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * len(curve)
    assert {r["variant"] for r in rows} == {"tiny"} and {r["seed"] for r in rows} == {"0", "1"}
    assert all(0 <= float(r["success"]) <= 1 for r in rows)
    # point_nd's goals and its point both stay in F = [-5, 5] x [-1, 1] (N = 2): a final
    # distance is finite and at most F's diagonal (+ the limits' give); no terminal there.
    assert all(0 <= float(r["final_distance"]) <= 2 * 26 ** 0.5 + 0.1 for r in rows)
    assert {float(r["terminated"]) for r in rows} == {0.0}
    assert all(0 <= float(r["saturation"]) <= 1 for r in rows)
    # Where falls lie (evaluate.fall_stats): none in a point env, so shares 0, means empty.
    assert {(r["fell_before_success"], r["fell_after_success"]) for r in rows} == {("0.0", "0.0")}
    assert {(r["fall_time"], r["fall_distance"]) for r in rows} == {("", "")}
    assert all(p["fall_time"] == [None, None] for p in curve)  # null in strict JSON
    assert (out / "success_vs_wallclock.png").stat().st_size > 0
    # Each eval after a chunk carries that chunk's training metrics (HER's critic: td_loss).
    assert curve[0]["train"] == {} and all(isinstance(p["train"]["td_loss"], float)
                                           for p in curve[1:])
    assert " | td_loss " in printed
    # Per eval goal (seeds, K), and where it fails over the last evals (failure_map).
    goals = result["eval_goals"]
    assert all(np.shape(p[name]) == (2, len(goals)) for p in curve
               for name in ("success_per_goal", "fell_per_goal"))
    np.testing.assert_allclose([np.mean(p["success_per_goal"], axis=1) for p in curve],
                               [p["success"] for p in curve], atol=1e-4)
    fmap = result["failure_map"]
    assert fmap["evals"] == len(curve) and sum(g["goals"] for g in fmap["sectors"].values()) \
        == len(goals) == sum(g["goals"] for g in fmap["bands"].values())
    assert "[tiny] where it fails, last" in printed
    # --save-learner: the final learner of both seeds, back into a fresh program's runners.
    check_saved_learner(bench, out / "tiny.learner.npz", result)

    # The same flags and --state: go on to 12 s; the first run's evals are kept as they were.
    assert sorted(p.name for p in state.iterdir()) == ["tiny.json", "tiny.npz"]
    assert bench.main([*flags, "--minutes", "0.2", "--out", str(tmp_path / "more")]) == 0
    assert "[tiny] continuing from" in capsys.readouterr().out
    (more,) = json.loads((tmp_path / "more" / "learning_speed.json").read_text())["variants"]
    assert more["curve"][:len(curve)] == curve and len(more["curve"]) > len(curve)
    assert more["resumed"] == [{"wall_s": walls[-1], "env_steps": steps[-1]}]
    later = more["curve"][len(curve) - 1:]
    assert all(a["wall_s"] < b["wall_s"] and a["env_steps"] < b["env_steps"]
               for a, b in zip(later, later[1:], strict=False))
    assert more["env_steps_per_seed"] > result["env_steps_per_seed"]
    # A budget the saved run has spent already: nothing more to train; its curve as it was.
    assert bench.main([*flags, "--minutes", "0.01", "--out", str(tmp_path / "spent")]) == 0
    (spent,) = json.loads((tmp_path / "spent" / "learning_speed.json").read_text())["variants"]
    assert spent["curve"] == more["curve"] and spent["complete"]
    # Other flags against that state: one line, exit 2, before anything trains or is written.
    other = [f if f != f"tiny={json.dumps(TINY)}" else
             f"tiny={json.dumps({**TINY, 'batch_size': 8})}" for f in flags]
    assert bench.main([*other, "--minutes", "0.3", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tiny was saved for another config or seeds" in err
    assert not (tmp_path / "bad").exists()


def test_fall_summary_names_the_falls_only_where_there_are_some(bench):
    point = {"fell_before_success": [0.5, 0.3], "fall_time": [0.2, None],
             "fall_distance": [2.0, 3.0]}
    assert bench.fall_summary(point) == " | falls before g* 0.40 at t/T 0.20, 2.5 from g*"
    causes = {**point, "fall_upside_down": [1.0, 0.5], "fall_too_low": [0.0, 0.0],
              "fall_too_high": [0.0, 0.5], "fall_diverged": [None, 0.0]}
    assert bench.fall_summary(causes) == (" | falls before g* 0.40 at t/T 0.20, 2.5 from g* "
                                          "(upside down 0.75, too high 0.25)")
    assert bench.fall_summary({"fell_before_success": [0.0, 0.0]}) == ""
    assert bench.fall_summary({}) == ""  # curves written before the fields existed


def check_saved_learner(bench, path, result):
    """The saved learner loads into a fresh program of the same config (its seeds' slots equal
    the saved arrays, the optimiser's moments left as initialised); a program of another
    learner's size is refused with a StateError."""
    import jax

    from rerl_jax import sweep
    from rerl_jax.config import config_from_dict

    cfg = config_from_dict(result["config"])
    program = sweep.compile_sweep(cfg, 2, devices=[jax.devices()[0]])
    keys, _, hps = program.place(sweep.stack_runs([cfg.hp] * 2, [0, 1], program.num_slots))
    fresh = program.init(keys, hps)
    loaded, meta = bench.load_learner(path, fresh)
    assert meta["seeds"] == [0, 1] and meta["env_steps"] == result["curve"][-1]["env_steps"]
    with np.load(path) as data:
        saved = {k: data[k] for k in data.files if k != "__meta__"}
    assert saved and not any(n in k for k in saved for n in bench.OPTIMISER_LEAVES)
    flat, _ = jax.tree_util.tree_flatten_with_path(loaded.learner)
    for key_path, leaf in flat:
        key = jax.tree_util.keystr(key_path)
        if key in saved:
            np.testing.assert_array_equal(np.asarray(leaf)[:2], saved[key])
    changed = [k for k in saved if not np.array_equal(saved[k], np.asarray(
        dict((jax.tree_util.keystr(p), v) for p, v in
             jax.tree_util.tree_flatten_with_path(fresh.learner)[0])[k])[:2])]
    assert changed  # training moved the networks away from their initial values
    wider = dataclasses.replace(cfg, ddpg=dataclasses.replace(cfg.ddpg, actor_hidden=(48,)))
    other = sweep.compile_sweep(wider, 2, devices=[jax.devices()[0]])
    keys, _, hps = other.place(sweep.stack_runs([wider.hp] * 2, [0, 1], other.num_slots))
    with pytest.raises(bench.StateError, match="leaf"):
        bench.load_learner(path, other.init(keys, hps))
    # fall_anatomy.py reads the file too; point_nd has no health check, so nothing to dissect.
    anatomy = load_script(ROOT / "experiments" / "bench" / "fall_anatomy.py", "fall_anatomy")
    assert anatomy.main(["--learner", str(path), "--seed-index", "1"]) == 0
    assert anatomy.main(["--learner", str(path), "--seed-index", "2"]) == 2


def test_failure_map_against_hand_counts(bench):
    """Goals E (2, 0), N (0, 3) and W far (-6, 0); one seed, two evals in the window (the first,
    at 0 s, lies outside a 60 s window). Failures: E in both, N in one, W never; N's one fell."""
    goals = [[2.0, 0.0], [0.0, 3.0], [-6.0, 0.0]]
    old = {"wall_s": 0.0, "success_per_goal": [[0.0, 0.0, 0.0]], "fell_per_goal": [[1, 1, 1]]}
    curve = [old,
             {"wall_s": 100.0, "success_per_goal": [[0.0, 1.0, 1.0]],
              "fell_per_goal": [[0.0, 0.0, 0.0]]},
             {"wall_s": 130.0, "success_per_goal": [[0.0, 0.0, 1.0]],
              "fell_per_goal": [[0.0, 1.0, 0.0]]}]
    fmap = bench.failure_map(goals, curve, window_s=60.0)
    assert fmap["evals"] == 2
    assert fmap["sectors"] == {"E": {"goals": 1, "fail": 1.0, "fell": 0.0},
                               "N": {"goals": 1, "fail": 0.5, "fell": 0.5},
                               "W": {"goals": 1, "fail": 0.0, "fell": 0.0}}
    assert fmap["bands"] == {"<2.5": {"goals": 1, "fail": 1.0, "fell": 0.0},
                             "2.5-5": {"goals": 1, "fail": 0.5, "fell": 0.5},
                             ">=5": {"goals": 1, "fail": 0.0, "fell": 0.0}}
    # 3 failures, on E (2 of 2 evals) and N (1 of 2): all on goals failing ≥ half the evals.
    assert fmap["recurrent"] == 1.0
    # Independent draws at p = 1/2 over E = 2 evals: every count ≥ 1 is ≥ half, so also 1.
    assert fmap["recurrent_if_random"] == pytest.approx(1.0)
    line = bench.failure_map_line(fmap)
    assert "by direction E 1.00/0.00 N 0.50/0.50 W 0.00/0.00" in line
    # Two evals cannot tell recurrent failures from random ones (both shares are 1 above).
    assert line.endswith("recurrence needs ≥ 3 evals in the window (2 here)")
    three = bench.failure_map(goals, curve + [dict(curve[-1], wall_s=140.0)], window_s=60.0)
    assert "failures on goals that fail in ≥ half the evals" in bench.failure_map_line(three)
    assert bench.failure_map(goals, [{"wall_s": 0.0, "success": [0.1]}]) is None  # old curves
    assert bench.failure_map(None, curve) is None


def test_chunk_means_are_over_seeds_and_iterations_without_nan_or_padding(bench):
    """A chunk's metrics (S = 3 slots, the third padding; I = 2 iterations) against a loop."""
    np = pytest.importorskip("numpy")
    grad = np.array([[1.0, 3.0], [5.0, np.nan], [100.0, 100.0]])
    empty = np.full((3, 2), np.nan)
    means = bench.chunk_means({"grad_norm": grad, "region0/max_value": empty}, seeds=2)
    assert means == {"grad_norm": round((1.0 + 3.0 + 5.0) / 3, 6), "region0/max_value": None}
    line = bench.metrics_summary({**means, "td_loss": 0.25}, "approx_kl,max_value,grad_norm")
    assert line == " | grad_norm 3"  # named order; absent and all-NaN metrics left out
    assert bench.metrics_summary(means, "region0/max_value,max_value") == ""
    assert bench.metrics_summary({}, bench.PRINT_METRICS) == ""


@pytest.mark.parametrize("args, message", [
    (["--variants", "nope"], "unknown variant 'nope'"),
    (["--variant-json", "x={not json"], "--variant-json x: bad JSON"),
    (["--variant-json", 'x={"no_such_field": 1}'], "unknown field(s) ['no_such_field']"),
    (["--variant-json", 'x={"hp": {"gamma": 2}}'], "hp.gamma must be in [0, 1)"),
    (["--variant-json", 'ref={"hp": {"gamma": 0.9}}'], "that name is a built-in variant"),
    (["--variant-json", "x={}", "--variant-json", "x={}"], "--variant-json x given more than once"),
])
def test_bad_input_is_one_line_and_exit_2(bench, tmp_path, capsys, args, message):
    code = bench.main(["--env", "point_nd", "--out", str(tmp_path / "out"), *args])
    assert code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written



def test_variants_run_in_the_order_named_json_ones_by_name_too(bench):
    """--variants may name a --variant-json variant; the JSON ones not named run last."""
    args = bench.parse_args(["--variants", "mine,ref", "--variant-json", 'mine={"seed": 3}',
                             "--variant-json", 'later={"seed": 4}'])
    assert bench.requested_variants(args) == [("mine", {"seed": 3}), ("ref", {}),
                                              ("later", {"seed": 4})]
    args = bench.parse_args(["--variant-json", 'mine={"seed": 3}'])  # --variants defaults to ref
    assert [name for name, _ in bench.requested_variants(args)] == ["ref", "mine"]


def test_every_named_variant_is_a_valid_config(bench):
    """Each built-in variant's overrides name real fields with valid values (checked as the
    bench does, without building the trainer), with the method whose section it sets."""
    from rerl_jax.cli import env_defaults
    from rerl_jax.config import config_from_dict, validate

    for name, overrides in bench.VARIANTS.items():
        method = "hgg" if "hgg" in overrides else "rerl_ppo" if "ppo" in overrides else "rerl"
        base = dataclasses.replace(env_defaults("point_maze", method), method=method)
        validate(config_from_dict(overrides, base=base, where=f"variant {name}"))


def test_the_gpu_plans_name_known_envs_methods_and_variants(bench):
    """Every "ENV METHOD VARIANTS MINUTES" job of gpu_plan.sh names things that exist, so a
    device call (scarce) is not spent on a typo."""
    import re  # noqa: PLC0415

    import envs  # noqa: PLC0415
    from rerl_jax import methods  # noqa: PLC0415

    plan = (ROOT / "experiments" / "bench" / "gpu_plan.sh").read_text()
    # "ENV METHOD VARIANTS MINUTES [EVAL_S]": VARIANTS a comma list of processes, each of one
    # variant or of several joined by "+" (run one after the other by one process).
    # VARIANTS may be a default that the caller can override: ${VARIANTS:-a,b}.
    job = r'"(\w+) (\w+) (?:\$\{VARIANTS:-)?([\w,+]+)\}? (?:\$m|[\d.]+)(?: \d+)?"'
    jobs = re.findall(job, plan)
    assert len(jobs) >= 8 and any("+" in variants for _, _, variants in jobs)
    for env, method, variants in jobs:
        assert env in envs.names(), env
        if method == "brax_ppo":  # brax_ppo_reference.py, gpu_learning.sh's 3-seed job
            assert variants == "ref", variants
            continue
        assert method in methods.names(), (env, method)
        assert set(re.split(r"[,+]", variants)) <= set(bench.VARIANTS), variants
    # Each mode stays within gpu_learning.sh's MAX_JOBS of processes: 8 by default (session 21:
    # 19 at once compiled for minutes on the 16 CPU cores, and the script refuses more), or
    # the mode's own MAX_JOBS=N.
    for name, body in re.findall(r"\n  (\w+)\)\n(.*?)\n    ;;", plan, flags=re.S):
        cap = re.search(r"MAX_JOBS=(\d+)", body)
        runs = [3 if method == "brax_ppo" else len(variants.split(","))
                for _, method, variants in re.findall(job, body)]
        assert sum(runs) <= (int(cap[1]) if cap else 8), name
    script = (ROOT / "experiments" / "bench" / "gpu_learning.sh").read_text()
    assert "MAX_JOBS:-8" in script


def test_gpu_learning_refuses_more_processes_than_max_jobs(tmp_path):
    """More processes than MAX_JOBS is a one-line error and exit 2, before anything starts."""
    import os  # noqa: PLC0415
    import subprocess  # noqa: PLC0415

    script = ROOT / "experiments" / "bench" / "gpu_learning.sh"
    env = {**os.environ, "OUT": str(tmp_path), "MAX_JOBS": "2"}
    done = subprocess.run(["bash", str(script), "point_nd her ref,nstep5,nstep1 1"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "3 processes asked for, MAX_JOBS is 2" in done.stderr
    assert not list(tmp_path.glob("*.log"))
    # Variants joined by "+" are one process; commas still split.
    done = subprocess.run(["bash", str(script), "point_nd her ref+n3+n4,nstep5,nstep1 1 8"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "3 processes asked for" in done.stderr


def test_gpu_learning_passes_seeds_and_refuses_bad_ones(tmp_path):
    """SEEDS=K reaches every learning_speed.py process as --seeds K (none without it); a SEEDS
    that is not a positive integer is a one-line error and exit 2 before anything starts.
    python3 and nvidia-smi are stubs that record their arguments."""
    import os  # noqa: PLC0415
    import subprocess  # noqa: PLC0415

    stubs = tmp_path / "bin"
    stubs.mkdir()
    for tool in ("python3", "nvidia-smi"):
        (stubs / tool).write_text(f'#!/usr/bin/env bash\necho "$*" >> "{tmp_path}/{tool}.args"\n')
        (stubs / tool).chmod(0o755)
    script = ROOT / "experiments" / "bench" / "gpu_learning.sh"

    def run(seeds):
        out = tmp_path / f"out{seeds}"
        env = {**os.environ, "OUT": str(out), "PATH": f"{stubs}:{os.environ['PATH']}"}
        if seeds is not None:
            env["SEEDS"] = seeds
        (tmp_path / "python3.args").unlink(missing_ok=True)
        done = subprocess.run(["bash", str(script), "point_nd her ref,nstep5 1"], env=env,
                              capture_output=True, text=True, timeout=60)
        args = tmp_path / "python3.args"
        calls = args.read_text().splitlines() if args.exists() else []
        return done, [c for c in calls if "learning_speed.py" in c]

    done, calls = run("5")
    assert done.returncode == 0 and len(calls) == 2
    assert all("--seeds 5" in c for c in calls)
    done, calls = run(None)
    assert done.returncode == 0 and len(calls) == 2 and not any("--seeds" in c for c in calls)
    for bad in ("0", "three", "-2"):
        done, calls = run(bad)
        assert done.returncode == 2 and not calls and not (tmp_path / f"out{bad}").exists()
        message = f"gpu_learning.sh: SEEDS must be a positive integer, got '{bad}'"
        assert done.stderr.strip() == message


def test_barrier_waits_for_the_other_processes(bench, tmp_path):
    """wait_for_peers returns once --barrier-size marks are there, and trains anyway (saying so)
    after --barrier-timeout when a process never comes; no barrier, no wait."""
    said = []
    args = bench.parse_args(["--barrier", str(tmp_path / "b"), "--barrier-size", "2",
                             "--barrier-timeout", "0.3"])
    waited = bench.wait_for_peers(args, said.append)
    assert 0.3 <= waited < 3.0
    assert said == ["barrier: 1 of 2 processes compiled after 0.3 s; training anyway"]
    (tmp_path / "b" / "other.compiled").touch()  # a second process is ready
    args.barrier_timeout = 30.0
    assert bench.wait_for_peers(args, said.append) < 1.0 and len(said) == 1
    assert bench.wait_for_peers(bench.parse_args([]), said.append) == 0.0


@pytest.mark.parametrize("flags, message", [
    (["--barrier-size", "0"], "--barrier-size must be >= 1, got 0"),
    (["--barrier-timeout", "-1"], "--barrier-timeout must be >= 0, got -1.0"),
])
def test_barrier_flags_bad_input(bench, flags, message):
    with pytest.raises(bench.InputError, match=message):
        bench.parse_args(flags)


def test_a_variant_with_no_chunk_says_so_not_nan(bench):
    """A budget spent before the first chunk (compile-heavy variant, short --minutes) leaves no
    env steps/s to report: the table says "no chunk" instead of printing nan."""
    result = {"name": "v", "complete": True, "method": "her", "device_kind": "cpu",
              "seeds": [0], "env_steps_per_s": float("nan"), "compile_s": 1.0,
              "time_to": {str(level): None for level in bench.LEVELS},
              "success_at_min": {str(m): None for m in bench.MARKS_MIN},
              "last_window": {"evals": 1, "mean": 0.0, "std": 0.0},
              "final": {"mean": 0.0, "std": 0.0}, "env_steps_per_seed": 0}
    row = bench.table([result]).splitlines()[-1]
    assert "| no chunk |" in row and "nan" not in row


def test_last_window_is_each_seeds_mean_over_the_last_evals(bench):
    """summarise's "last 2 min": per seed, the mean success over the evals at or after
    wall − LAST_WINDOW_S, then mean and std over seeds — against a Python loop on a random
    curve whose evals straddle the window's edge."""
    import numpy as np

    rng = np.random.default_rng(0)
    walls = np.sort(rng.uniform(0, 400, size=14))
    walls[0] = 0.0
    curve = [{"wall_s": float(w), "env_steps": 1000 * i,
              "success": [float(v) for v in rng.uniform(size=3)]}
             for i, w in enumerate(walls)]
    got = bench.summarise(curve, chunks=13, train_s=300.0, eval_s=10.0, seeds=3)["last_window"]

    edge = curve[-1]["wall_s"] - bench.LAST_WINDOW_S
    inside = [p for p in curve if p["wall_s"] >= edge]
    per_seed = [sum(p["success"][r] for p in inside) / len(inside) for r in range(3)]
    mean = sum(per_seed) / 3
    std = (sum((v - mean) ** 2 for v in per_seed) / 3) ** 0.5
    assert 1 < got["evals"] == len(inside) < len(curve)
    assert got["per_seed"] == pytest.approx(per_seed)
    assert got["mean"] == pytest.approx(mean) and got["std"] == pytest.approx(std)
    # A curve of one eval: the window is that eval.
    one = bench.summarise(curve[:1], chunks=0, train_s=0.0, eval_s=1.0, seeds=3)["last_window"]
    assert one["evals"] == 1 and one["per_seed"] == pytest.approx(curve[0]["success"])
