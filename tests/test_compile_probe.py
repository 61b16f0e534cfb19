# ruff: noqa: E501  (HLO text lines are long)
"""experiments/bench/compile_probe.py: its reading of an HLO text dump (the fusions, their sizes
and JAX scopes) on a small hand-written module, and bad input."""

from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
MODULE = """HloModule jit_train_chunk

%fused_computation.1 (param_0: f32[8]) -> f32[] {
  %param_0 = f32[8]{0} parameter(0)
  %mul = f32[8]{0} multiply(%param_0, %param_0), metadata={op_name="jit(train_chunk)/while/body/proposers.rerl.score/mul"}
  %c = f32[] constant(0)
  ROOT %r = f32[] reduce(%mul, %c), dimensions={0}, to_apply=%add, metadata={op_name="jit(train_chunk)/while/body/proposers.rerl.score/reduce_sum"}
}

%fused_computation.2 (param_0.1: f32[8]) -> f32[8] {
  %param_0.1 = f32[8]{0} parameter(0)
  ROOT %neg = f32[8]{0} negate(%param_0.1), metadata={op_name="jit(train_chunk)/vmap()/learner/neg"}
}

ENTRY %main (p: f32[8]) -> f32[] {
  %p = f32[8]{0} parameter(0)
  %loop_negate_fusion = f32[8]{0} fusion(%p), kind=kLoop, calls=%fused_computation.2
  ROOT %input_reduce_fusion = f32[] fusion(%loop_negate_fusion), kind=kInput, calls=%fused_computation.1
}
"""


@pytest.fixture(scope="module")
def probe():
    return load_script(ROOT / "experiments" / "bench" / "compile_probe.py", "compile_probe")


def test_fusions_sizes_kinds_and_scopes(probe):
    found = probe.fusions(MODULE)
    assert [(f["name"], f["kind"], f["instructions"]) for f in found] == [
        ("input_reduce_fusion", "kInput", 4), ("loop_negate_fusion", "kLoop", 2)]
    assert found[0]["sources"] == [("proposers.rerl.score/mul", 1),
                                   ("proposers.rerl.score/reduce_sum", 1)]
    assert found[1]["sources"] == [("learner/neg", 1)]


def test_report_reads_a_dump(probe, tmp_path):
    (tmp_path / "module_0001.jit_train_chunk.sm_9.0_gpu_after_optimizations.txt").write_text(
        MODULE)
    text = probe.report(tmp_path, top=1)
    assert "2 fusions, 1 named after a reduce" in text
    assert text.count("input_reduce_fusion") == 2  # the largest of all, and of the reductions
    assert probe.report(tmp_path / "nothing-here", top=1).startswith("no fused module")


def test_bad_input(probe, tmp_path, capsys):
    assert probe.main(["--dump-only", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.startswith("error: --dump-only")
    assert probe.main(["--top", "0"]) == 2
