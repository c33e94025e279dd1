"""Tests of experiments.analysis.questionnaire (paper Table 3)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from experiments.analysis.questionnaire import (
    TABLE3_ITEMS,
    compare_algorithms,
    driver_scores,
    mean_score_per_algorithm,
    read_responses,
    validate_responses,
)
from hwp_env.errors import DataFormatError

# The paper's averages are multiples of 1/12 (P 51/12 = 4.25, C1 40/12 = 3.33,
# C2 37/12 = 3.08), so 12 drivers x 5 items = 60 answers reproduce them exactly with
# grade sums 255, 200 and 185.
PAPER_SUMS = {"P": 255, "C1": 200, "C2": 185}


def paper_like_responses(n_drivers: int = 12) -> pd.DataFrame:
    rows = []
    for algorithm, total in PAPER_SUMS.items():
        n = n_drivers * 5
        base, extra = divmod(total, n)
        grades = np.full(n, base)
        grades[np.arange(extra) * (n // max(extra, 1))] += 1  # spread the higher grades
        for k, grade in enumerate(grades):
            rows.append(
                {"driver_id": f"S{k // 5 + 1}", "algorithm": algorithm, "item": k % 5 + 1,
                 "grade": int(grade)}
            )
    return pd.DataFrame(rows)


def test_table3_items():
    assert list(TABLE3_ITEMS) == [1, 2, 3, 4, 5]
    assert TABLE3_ITEMS[4] == "Willingness to take over (strong~weak)"


def test_paper_means_from_csv(tmp_path):
    path = tmp_path / "responses.csv"
    paper_like_responses().to_csv(path, index=False)
    responses = read_responses(path)
    means = mean_score_per_algorithm(responses)
    assert {k: round(v, 2) for k, v in means.items()} == {"P": 4.25, "C1": 3.33, "C2": 3.08}
    assert list(responses.columns) == ["driver_id", "algorithm", "item", "grade"]


def test_wide_format_equals_long():
    long = paper_like_responses()
    wide = long.pivot(index=["driver_id", "algorithm"], columns="item", values="grade")
    wide.columns = [f"item_{i}" for i in wide.columns]
    wide = wide.reset_index()
    assert mean_score_per_algorithm(wide) == pytest.approx(mean_score_per_algorithm(long))


def test_driver_scores_and_anova():
    scores = driver_scores(paper_like_responses())
    assert scores.shape == (36, 3)
    res = compare_algorithms(paper_like_responses())
    assert res.means == pytest.approx({"P": 51 / 12, "C1": 40 / 12, "C2": 37 / 12})
    assert res.one_way.df == (2, 33)
    assert res.repeated.df == (2, 22)
    assert res.one_way.p < 1e-6 and res.repeated.p < 1e-6
    assert res.friedman is not None and res.friedman.p < 0.01


def _with(row: int, **changes) -> pd.DataFrame:
    table = paper_like_responses()
    for key, value in changes.items():
        table[key] = table[key].astype(object)
        table.loc[row - 2, key] = value  # CSV row numbers: header is line 1
    return table


@pytest.mark.parametrize(
    ("table", "match"),
    [
        (_with(5, grade=6), r"^column 'grade', row 5: 6 is invalid; use an integer 1-5$"),
        (_with(7, grade=0), r"column 'grade', row 7: 0 is invalid"),
        (_with(3, grade=3.5), r"column 'grade', row 3: 3.5 is invalid"),
        (_with(4, grade="good"), r"column 'grade', row 4: 'good' is invalid"),
        (_with(9, grade=np.nan), r"^column 'grade', row 9: the cell is empty; every answer needs an integer 1-5 "
                                 r"\(drop the row of a question not answered\)$"),
        (_with(9, grade="  "), r"^column 'grade', row 9: the cell is empty"),
        (_with(3, grade=int("9" * 1200)), r"^column 'grade', row 3: '9{59}\.\.\. \(1200 characters\) is invalid"),
        (_with(4, grade="x" * 1200), r"^column 'grade', row 4: 'x{59}\.\.\. \(1200 characters\) is invalid; use an "
                                     r"integer 1-5$"),
        (_with(8, grade=" "), r"^column 'grade', row 8: the cell is empty; every answer needs an integer 1-5 "
                                 r"\(drop the row of a question not answered\)$"),
        (_with(4, grade=None), r"^column 'grade', row 4: the cell is empty; every answer needs an integer 1-5 "
                                 r"\(drop the row of a question not answered\)$"),
        (_with(6, grade=float("inf")), r"^column 'grade', row 6: inf is invalid; use an integer 1-5$"),
        (_with(6, item=6), r"column 'item', row 6: 6 is invalid"),
        (_with(2, driver_id=" "), r"column 'driver_id', row 2: the cell is empty"),
        (_with(3, item=1), r"row 3: driver 'S1' answered item 1 for algorithm 'P' twice"),
        (pd.DataFrame({"driver": ["a"], "score": [3]}), r"responses need columns driver_id"),
        (paper_like_responses().iloc[:0], r"has no rows"),
    ],
)
def test_invalid_responses(table, match):
    with pytest.raises(DataFormatError, match=match):
        validate_responses(table)


def test_incomplete_questionnaire_rejected_for_anova():
    table = paper_like_responses().iloc[1:]
    with pytest.raises(DataFormatError, match=r"driver 'S1' answered 4 of 5 items for algorithm 'P'"):
        compare_algorithms(table)


def test_read_errors(tmp_path):
    with pytest.raises(DataFormatError, match="does not exist"):
        read_responses(tmp_path / "missing.csv")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(DataFormatError, match="not a readable CSV"):
        read_responses(empty)
    bad = tmp_path / "bad.csv"
    bad.write_text("driver_id,algorithm,item,grade\nS1,P,1,7\n")
    with pytest.raises(DataFormatError, match=rf"^{bad}: column 'grade', row 2: 7 is invalid"):
        read_responses(bad)


def test_the_pilot_names_are_normalised_and_unknown_ones_refused(tmp_path, capsys):
    """Issue 27: ``c1`` and ``C3`` were pilots of their own; C1 averaged over 1 driver under "(2 drivers)"."""
    from experiments.cli import main

    answers = tmp_path / "answers.csv"
    rows = [f"S{d},{a},{i},{g}" for d, a, g in (("1", "P", 5), ("1", "C1", 3), ("2", "P", 4), ("2", "c1", 2))
            for i in range(1, 6)]
    answers.write_text("driver_id,algorithm,item,grade\n" + "\n".join(rows) + "\n")
    long = read_responses(answers)
    assert sorted(set(long["algorithm"])) == ["C1", "P"]
    assert mean_score_per_algorithm(long) == {"P": 4.5, "C1": 2.5}
    assert main(["questionnaire", str(answers), "--out", str(tmp_path / "t3.csv")]) == 0
    assert capsys.readouterr().out == ("hwp questionnaire: mean score P 4.50, C1 2.50 (2 drivers); written to "
                                       f"{tmp_path / 't3.csv'}\n")
    answers.write_text(answers.read_text() + "S2,C3,1,4\n")
    before = (tmp_path / "t3.csv").read_bytes()
    assert main(["questionnaire", str(answers), "--out", str(tmp_path / "t3.csv"), "--force"]) == 2
    assert capsys.readouterr().err == (f"hwp questionnaire: error: {answers}: column 'algorithm', row 22: 'C3' is not "
                                       "a pilot; use one of P, C1, C2 (any case)\n")
    assert (tmp_path / "t3.csv").read_bytes() == before


def test_a_mean_over_fewer_drivers_says_so(tmp_path, capsys):
    from experiments.cli import main

    answers = tmp_path / "answers.csv"
    answers.write_text("driver_id,algorithm,item_1,item_2,item_3,item_4,item_5\nS1,P,5,5,5,5,5\nS2,P,4,4,4,4,4\n"
                       "S1,C1,3,3,3,3,3\n")
    assert main(["questionnaire", str(answers), "--out", str(tmp_path / "t3.csv")]) == 0
    assert capsys.readouterr().out == ("hwp questionnaire: mean score P 4.50 (2 drivers), C1 3.00 (1 driver); "
                                       f"written to {tmp_path / 't3.csv'}\n")


def test_the_same_answer_in_two_cases_is_a_duplicate():
    table = pd.DataFrame({"driver_id": ["S1", "S1"], "algorithm": ["C2", "c2"], "item": [1, 1], "grade": [3, 4]})
    with pytest.raises(DataFormatError, match=r"^row 3: driver 'S1' answered item 1 for algorithm 'C2' twice"):
        validate_responses(table)
