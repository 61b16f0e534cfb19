"""experiments/bench/curves_table.py against hand-computed marks, areas and levels."""

import pytest

from tests.scripts import ROOT, load_script

HEADER = "variant,method,seed,eval,wall_s,env_steps,success\n"
# a: two seeds, mean curve 0, 0.4, 0.8 at 0, 0.2 M, 0.4 M; b: ends at 0.1 M.
ROWS = ["a,rerl,0,0,0,0,0.0", "a,rerl,0,1,1,200000,0.5", "a,rerl,0,2,2,400000,1.0",
        "a,rerl,1,0,0,0,0.0", "a,rerl,1,1,1,200000,0.3", "a,rerl,1,2,2,400000,0.6",
        "b,her,0,0,0,0,0.2", "b,her,0,1,1,100000,0.9"]


@pytest.fixture(scope="module")
def tool():
    return load_script(ROOT / "experiments" / "bench" / "curves_table.py", "curves_table")


@pytest.fixture
def curves(tmp_path):
    path = tmp_path / "curves.csv"
    path.write_text(HEADER + "\n".join(ROWS) + "\n")
    return str(path)


def rows(printed: str) -> dict[str, list[str]]:
    lines = printed.strip().splitlines()[2:]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    return {c[0]: c[2:] for c in cells}


@pytest.mark.parametrize("rule,auc_04,auc_03", [("trapezoid", "0.400", "0.300"),
                                                ("step", "0.200", "0.133")])
def test_marks_areas_and_level(tool, curves, capsys, rule, auc_04, auc_03):
    # trapezoid over [0, 0.4 M]: (0 + 0.4)/2·0.2 + (0.4 + 0.8)/2·0.2 = 0.16, / 0.4 = 0.4;
    # over [0, 0.3 M]: 0.04 + (0.4 + 0.6)/2·0.1 = 0.09, / 0.3.
    # step: 0.4·0.2 / 0.4 and 0.4·0.1 / 0.3.
    for end, expected in ((0.4, auc_04), (0.3, auc_03)):
        assert tool.main([curves, "--marks", "0.2,0.4", "--auc", str(end), "--auc-rule", rule,
                          "--level", "0.5"]) == 0
        table = rows(capsys.readouterr().out)
        assert table["a"] == ["0.400 ± 0.100", "0.800 ± 0.200", expected, "0.40"]
        # b's curve ends at 0.1 M: 0.2 M is within one eval interval, 0.4 M is not.
        assert table["b"] == ["0.900 ± 0.000", "—", "—", "0.10"]


def test_label_joins_seeds_run_apart(tool, tmp_path, capsys):
    for name, seed, success in (("x", 0, 0.2), ("y", 1, 0.6)):
        (tmp_path / f"{name}.csv").write_text(
            HEADER + f"{name},rerl,{seed},0,0,0,0.0\n{name},rerl,{seed},1,1,100000,{success}\n")
    assert tool.main([f"both={tmp_path / 'x.csv'}", f"both={tmp_path / 'y.csv'}",
                      "--marks", "0.1"]) == 0
    assert rows(capsys.readouterr().out) == {"both": ["0.400 ± 0.200"]}


def test_level_never_reached(tool, curves, capsys):
    assert tool.main([curves, "--level", "0.95"]) == 0
    assert rows(capsys.readouterr().out)["a"] == ["—"]


@pytest.mark.parametrize("text", [HEADER + "a,rerl,0,0,0,100,0.5\n",  # no eval at 0 steps
                                  "variant,seed\na,0\n",  # not learning_speed's columns
                                  HEADER])  # no rows
def test_bad_input_one_line_exit_2(tool, tmp_path, capsys, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    assert tool.main([str(path), "--marks", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("curves_table: ") and err.count("\n") == 1
