"""User-acceptance questionnaire of the validation experiment (paper section 4.3, Table 3).

After each test drive the driver grades five items from 1 to 5 (:data:`TABLE3_ITEMS`).
The paper reports the mean score per algorithm (P 4.25, C1 3.33, C2 3.08).

File format (CSV, UTF-8, header row required), either

* long: columns ``driver_id, algorithm, item, grade``, one row per answer, ``item`` an
  integer 1-5 and ``grade`` an integer 1-5; or
* wide: columns ``driver_id, algorithm, item_1, ..., item_5``, one row per driver and
  algorithm.

Extra columns are ignored. ``algorithm`` is one of the rides' pilots :data:`ALGORITHMS`, in
any case (``c1`` is ``C1``); another name is refused rather than counted as a pilot of its
own. Every (driver, algorithm, item) may appear once. Item 4 is
graded "strong~weak" willingness to take over, so a high grade is good on every item and
the grades are averaged as they are (no reverse coding).
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from experiments.analysis.statistics import ConditionComparison, compare_conditions
from hwp_env.errors import DataFormatError
from hwp_env.messages import cut, echo, show_path

__all__ = [
    "ALGORITHMS",
    "GRADES",
    "ITEMS",
    "TABLE3_ITEMS",
    "compare_algorithms",
    "driver_scores",
    "mean_score_per_algorithm",
    "questionnaire_table",
    "read_responses",
    "validate_responses",
]

#: Table 3 of the paper: item number -> text (the grade scale in brackets).
TABLE3_ITEMS: dict[int, str] = {
    1: "Comprehension of the driving behaviours (bad~good)",
    2: "Acceptance of following distance (bad~good)",
    3: "Acceptance of lateral position (bad~good)",
    4: "Willingness to take over (strong~weak)",
    5: "Satisfaction with the automated driving algorithm (bad~good)",
}
ITEMS: tuple[int, ...] = tuple(TABLE3_ITEMS)
GRADES: tuple[int, ...] = (1, 2, 3, 4, 5)
#: The pilots a participant rides and grades (paper section 4): P and the comparisons C1, C2.
ALGORITHMS: tuple[str, ...] = ("P", "C1", "C2")

_KEYS = ["driver_id", "algorithm"]
_LONG = [*_KEYS, "item", "grade"]
_WIDE_ITEMS = [f"item_{i}" for i in ITEMS]


def _as_int(value: object, *, column: str, row: int, allowed: tuple[int, ...]) -> int:
    if value is None or (isinstance(value, float) and np.isnan(value)) or \
            (isinstance(value, str) and not value.strip()):
        raise DataFormatError(f"column {column!r}, row {row}: the cell is empty; every answer needs an integer "
                              f"{allowed[0]}-{allowed[-1]} (drop the row of a question not answered)")
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):  # OverflowError: a 1,000-digit integer
        number = float("nan")
    if not np.isfinite(number) or number != int(number) or int(number) not in allowed:
        shown = f"{number:g}" if np.isfinite(number) or isinstance(value, float) else echo(value)
        raise DataFormatError(
            f"column {column!r}, row {row}: {shown} is invalid; use an integer "
            f"{allowed[0]}-{allowed[-1]}"
        )
    return int(number)


def _algorithm(value: object, row: int) -> str:
    """The pilot named in a cell, case normalised (``c1`` -> ``C1``)."""
    name = str(value).strip().upper()
    if name not in ALGORITHMS:
        raise DataFormatError(f"column 'algorithm', row {row}: {str(value).strip()!r} is not a pilot; use one of "
                              f"{', '.join(ALGORITHMS)} (any case)")
    return name


def validate_responses(table: pd.DataFrame) -> pd.DataFrame:
    """Check a long or wide response table and return it in long format.

    Rows are numbered as in the CSV file (header = line 1, first data row = row 2).

    Returns:
        DataFrame with columns ``driver_id`` (str), ``algorithm`` (str), ``item`` (int)
        and ``grade`` (int).

    Raises:
        DataFormatError: missing columns, an empty table, an empty driver or algorithm,
            an algorithm not in :data:`ALGORITHMS`, an item or grade that is not an
            integer 1-5, or a duplicate answer (also one differing only in the case of
            the algorithm).
    """
    cols = set(table.columns)
    wide_format = not set(_LONG) <= cols
    if not wide_format:
        long = table[_LONG].copy()
        long["_row"] = np.arange(len(table)) + 2
    elif set(_KEYS) | set(_WIDE_ITEMS) <= cols:
        wide = table[[*_KEYS, *_WIDE_ITEMS]].copy()
        wide["_row"] = np.arange(len(table)) + 2
        long = wide.melt(id_vars=[*_KEYS, "_row"], var_name="item", value_name="grade")
        long["item"] = long["item"].str.removeprefix("item_").astype(int)
        long = long.sort_values(["_row", "item"], kind="stable")
    else:
        raise DataFormatError(
            f"responses need columns {', '.join(_LONG)} (or driver_id, algorithm, "
            f"item_1..item_5); got {', '.join(map(str, table.columns)) or 'none'}"
        )
    if long.empty:
        raise DataFormatError("the response table has no rows; expected one row per answer")
    records = []
    for driver, algorithm, item, grade, row in zip(
        long["driver_id"], long["algorithm"], long["item"], long["grade"], long["_row"]
    ):
        for key, value in (("driver_id", driver), ("algorithm", algorithm)):
            if pd.isna(value) or not str(value).strip():
                raise DataFormatError(f"column {key!r}, row {row}: the cell is empty; every answer needs one")
        item = _as_int(item, column="item", row=row, allowed=ITEMS)
        records.append(
            {
                "driver_id": str(driver).strip(),
                "algorithm": _algorithm(algorithm, row),
                "item": item,
                "grade": _as_int(grade, column=f"item_{item}" if wide_format else "grade", row=row, allowed=GRADES),
                "_row": int(row),
            }
        )
    out = pd.DataFrame.from_records(records)
    dup = out.duplicated(subset=["driver_id", "algorithm", "item"], keep="first")
    if dup.any():
        first = out[dup].iloc[0]
        raise DataFormatError(
            f"row {first['_row']}: driver {first['driver_id']!r} answered item "
            f"{first['item']} for algorithm {first['algorithm']!r} twice; keep one answer"
        )
    return out.drop(columns="_row").reset_index(drop=True)


def read_responses(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read and validate a questionnaire CSV (format in the module docstring).

    Raises:
        DataFormatError: a missing or unreadable file, or see :func:`validate_responses`.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataFormatError(f"questionnaire file {show_path(path)} does not exist; check the path")
    try:
        table = pd.read_csv(path, dtype={"driver_id": str, "algorithm": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise DataFormatError(f"questionnaire file {show_path(path)} is not a readable CSV: "
                              f"{cut(' '.join(str(err).split()))}") from None
    try:
        return validate_responses(table)
    except DataFormatError as err:
        raise DataFormatError(f"{show_path(path)}: {err}") from None


def mean_score_per_algorithm(responses: pd.DataFrame) -> dict[str, float]:
    """Mean grade over all drivers and items, per algorithm (the paper's average score).

    Args:
        responses: long or wide table (validated here).
    """
    long = validate_responses(responses)
    means = long.groupby("algorithm", sort=False)["grade"].mean()
    return {str(k): float(v) for k, v in means.items()}


def driver_scores(responses: pd.DataFrame) -> pd.DataFrame:
    """Each driver's mean grade over the five items, per algorithm (long table).

    Returns:
        DataFrame with columns ``driver_id``, ``algorithm``, ``score``.

    Raises:
        DataFormatError: a driver who did not answer every item for an algorithm.
    """
    long = validate_responses(responses)
    counts = long.groupby(["driver_id", "algorithm"], sort=False)["item"].nunique()
    incomplete = counts[counts < len(ITEMS)]
    if not incomplete.empty:
        driver, algorithm = incomplete.index[0]
        raise DataFormatError(
            f"driver {driver!r} answered {incomplete.iloc[0]} of {len(ITEMS)} items for "
            f"algorithm {algorithm!r}; complete or drop that questionnaire"
        )
    scores = long.groupby(["driver_id", "algorithm"], sort=False)["grade"].mean()
    return scores.rename("score").reset_index()


def compare_algorithms(responses: pd.DataFrame) -> ConditionComparison:
    """Across-algorithm statistics of the questionnaire score.

    The unit of analysis is the driver: each driver's mean over the five items, per
    algorithm (:func:`driver_scores`). Treating the 5 x n item grades as independent
    observations would inflate the degrees of freedom. Runs the paper's one-way ANOVA
    plus the repeated-measures ANOVA and Friedman test (every driver grades every
    algorithm); see :func:`experiments.analysis.statistics.compare_conditions`.
    """
    scores = driver_scores(responses)
    return compare_conditions(scores, subject="driver_id", condition="algorithm", value="score")


def questionnaire_table(responses: pd.DataFrame) -> pd.DataFrame:
    """Table 3: per item (1-5, then ``all``) and algorithm the mean grade, its SD and n.

    Args:
        responses: a long or wide answer table (validated here).
    """
    long = validate_responses(responses)
    algorithms = list(pd.unique(long["algorithm"]))
    rows = []
    for item in [*TABLE3_ITEMS, "all"]:
        part = long if item == "all" else long[long["item"] == item]
        for algorithm in algorithms:
            grades = part.loc[part["algorithm"] == algorithm, "grade"]
            rows.append({"item": item, "text": "mean of the five items" if item == "all" else TABLE3_ITEMS[item],
                         "algorithm": algorithm, "mean_grade": float(grades.mean()) if len(grades) else float("nan"),
                         "sd_grade": float(grades.std(ddof=1)) if len(grades) > 1 else float("nan"),
                         "n_answers": len(grades), "n_drivers": int(part.loc[part["algorithm"] == algorithm,
                                                                                   "driver_id"].nunique())})
    return pd.DataFrame(rows)
