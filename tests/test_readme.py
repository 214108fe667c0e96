"""The README's headline table says what `results/reference/paper.json` (the committed metrics of
`make shipped`) holds: every mean and interval bound at the precision it is printed with."""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the table's row labels (their start) -> the methods of the paper config's grid
ROWS = {
    "learned (": "learned",
    "learned, no communication": "learned_nocomm",
    "EM planner": "em",
    "cost-utility": "cost_utility",
    "nearest frontier": "nearest",
    "nearest, revisiting when uncertain": "nearest_revisit",
    "random frontier": "random",
}
# the table's columns with a mean and interval -> the metric they print
COLUMNS = {"η final": "exploration_ratio", "success (η ≥ 0.85)": "success_rate",
           "pose RMSE (m)": "rmse_pose", "landmark RMSE (m)": "rmse_landmark",
           "team distance (m)": "distance_total"}
CELL = re.compile(r"^([0-9.]+) \[([0-9.]+), ([0-9.]+)\]$")


def headline_table(text: str) -> tuple[list[str], list[list[str]]]:
    """The header and rows of the first table under '## Headline results'."""
    lines = text.split("## Headline results", 1)[1].split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines[start:end]]
    return cells[0], cells[2:]


def within_print(shown: str, value: float) -> bool:
    """`shown` is `value` rounded to as many decimals as `shown` prints."""
    decimals = len(shown.split(".")[1]) if "." in shown else 0
    return abs(float(shown) - value) <= 0.5 * 10 ** -decimals + 1e-9


def test_headline_table_is_the_committed_reference():
    reference = json.loads((ROOT / "results/reference/paper.json").read_text())
    header, body = headline_table((ROOT / "README.md").read_text())
    assert header[0] == "method" and set(COLUMNS) <= set(header)
    seen = set()
    for row in body:
        method = next((m for label, m in ROWS.items() if row[0].startswith(label)), None)
        assert method is not None, f"README headline row {row[0]!r}: which method is it?"
        seen.add(method)
        for column, metric in COLUMNS.items():
            cell = row[header.index(column)]
            m = CELL.match(cell)
            assert m, f"{method} {column}: {cell!r} is not 'mean [lo, hi]'"
            for shown, suffix in zip(m.groups(), ("", "_lo", "_hi")):
                value = reference[f"{method}/{metric}{suffix}"]
                assert within_print(shown, value), \
                    f"README {method} {column}{suffix}: {shown}, reference {value:.4f}"
    assert seen == set(ROWS.values())


@pytest.mark.parametrize("shown, value, ok", [("0.94", 0.9416, True), ("0.94", 0.9349, False),
                                              ("676", 676.24, True), ("676", 677.0, False),
                                              ("0.361", 0.3614, True), ("0.361", 0.3619, False)])
def test_within_print_is_rounding_at_the_printed_precision(shown, value, ok):
    assert within_print(shown, value) is ok


def _shown(value: float, digits: int) -> str:
    return f"{value:+.{digits}f}".replace("-", "−")


CONFIRMATION_QUOTES = ((("success", "nearest"), 3), (("pose RMSE", "nearest"), 3),
                       (("landmark RMSE", "nearest"), 3), (("return", "nearest"), 1),
                       (("return", "cost_utility"), 1), (("return", "em"), 1))


def _confirmation(name: str):
    """The learned team's rows of a committed targets table, and the README's text."""
    import pandas as pd
    t = pd.read_csv(ROOT / f"results/reference/{name}")
    return t[t["learner"] == "learned"].set_index(["target", "baseline"]), \
        (ROOT / "README.md").read_text()


def _interval(row, digits: int) -> str:
    """A bar's value and interval as the README prints them."""
    return (f"{_shown(row['value'], digits)} [{_shown(row['ci_lo'], digits)}, "
            f"{_shown(row['ci_hi'], digits)}]")


def _assert_quoted(t, text: str, name: str, keys) -> None:
    for key, digits in keys:
        shown = _interval(t.loc[key], digits)
        assert shown in text, f"README: {key} of {name} should read {shown}"


def _assert_missed_quoted(t, text: str, name: str) -> None:
    """Every missed bar's value and interval is in the README."""
    missed_keys = [(key, 1 if key[0] == "return" else 3) for key in t.index[~t["met"]]
                   if key[0] != "distance at success"]   # a ratio, without an interval
    _assert_quoted(t, text, f"{name} (a missed bar)", missed_keys)


def test_the_confirmation_in_the_readme_is_the_committed_one():
    """The README's reading of the declared test (`make shipped CONFIG=paper_confirm`) quotes
    `results/reference/paper_confirm_targets.csv`: the learned team's success, accuracy against
    nearest frontier and return against every planner, and whether every bar was met."""
    t, text = _confirmation("paper_confirm_targets.csv")
    _assert_quoted(t, text, "paper_confirm_targets.csv", CONFIRMATION_QUOTES)
    assert ("**every bar met**" in text) == bool(t["met"].all())


def test_the_from_scratch_confirmation_in_the_readme_is_the_committed_one():
    """The README's reading of the same test on policies trained from scratch (`make all
    CONFIG=paper_confirm`) quotes `results/reference/paper_confirm_scratch_targets.csv`: the
    same six numbers, every missed bar's value and interval, and how many bars were missed."""
    t, text = _confirmation("paper_confirm_scratch_targets.csv")
    _assert_quoted(t, text, "paper_confirm_scratch_targets.csv", CONFIRMATION_QUOTES)
    missed = int((~t["met"]).sum())
    assert f"**{missed} of {len(t)} bars missed**" in text
    _assert_missed_quoted(t, text, "paper_confirm_scratch_targets.csv")


def test_the_fresh_confirmation_in_the_readme_is_the_committed_one():
    """The README's reading of the test on 800 pairs nobody had read (`make shipped
    CONFIG=paper_confirm_9400`) quotes `results/reference/paper_confirm_9400_targets.csv`: the
    same six numbers, every missed bar, and how many bars were missed, said of that config."""
    t, text = _confirmation("paper_confirm_9400_targets.csv")
    _assert_quoted(t, text, "paper_confirm_9400_targets.csv", CONFIRMATION_QUOTES)
    said = re.search(r"CONFIG=paper_confirm_9400`[^*]*\*\*(\d+) of (\d+) bars missed\*\*", text)
    assert said, "README: the paper_confirm_9400 reading should say how many bars it missed"
    assert (int(said[1]), int(said[2])) == (int((~t["met"]).sum()), len(t))
    _assert_missed_quoted(t, text, "paper_confirm_9400_targets.csv")
