"""Training budgets of a suite's rows: every iteration from random initialisation counts.

A row that fine-tunes (``init_from``) spends its own ``train.steps`` on top of everything its
starting model spent, so its *total* is ``own + total(init_from)``. A suite with ``budget: N``
(N > 0) compares rows at the same total: every row that is not a starting model
(``start: true``) must total exactly N iterations, and a row whose own ``set`` does not name
``train.steps`` gets ``train.steps = N - total(init_from)`` (so a fine-tuned row and its
"continued" control spend what a row trained from scratch spends). Starting models give their
steps in their own ``set`` and total less than N; they are trained, evaluated and shown in the
report, but no verdict is drawn from them.
"""
from __future__ import annotations

from featrecon.config import load_config
from featrecon.errors import ConfigError

__all__ = ["explicit_steps", "own_steps", "total_steps", "check_budget"]


def explicit_steps(sets: list[str]) -> int | None:
    """The last ``train.steps=N`` among ``--set`` strings, or None."""
    found = None
    for s in sets:
        key, _, value = s.partition("=")
        if key.strip() == "train.steps":
            try:
                found = int(value)
            except ValueError:
                raise ConfigError(f"train.steps: expected an integer, got {value!r}") from None
    return found


def own_steps(suite, row: str) -> int:
    """Iterations row ``row`` trains itself (its ``train.steps``, derived from the budget when
    the suite has one and the row names none)."""
    spec = suite.rows[row]
    n = explicit_steps(spec.set)
    if n is not None:
        return n
    if suite.budget > 0 and not spec.start:
        before = total_steps(suite, spec.init_from) if spec.init_from else 0
        return suite.budget - before
    n = explicit_steps(suite.set)
    return n if n is not None else load_config(spec.config, list(suite.set) + list(spec.set)).train.steps


def total_steps(suite, row: str) -> int:
    """Iterations from random initialisation to the end of row ``row``: its own and those of the
    chain of models it starts from."""
    seen, total = set(), 0
    while row:
        if row in seen:
            raise ConfigError(f"{suite.path}: rows.{row}.init_from: the rows start from each other in a cycle")
        seen.add(row)
        total += own_steps(suite, row)
        row = suite.rows[row].init_from
    return total


def check_budget(suite) -> None:
    """ConfigError (one line, naming the row) unless every compared row totals ``suite.budget``."""
    if suite.budget <= 0:
        return
    where = suite.path
    if explicit_steps(suite.set) is not None:
        raise ConfigError(f"{where}: set: train.steps: a suite with a budget derives each row's steps from it; "
                          "give a starting row (start: true) its steps in its own set")
    for name, spec in suite.rows.items():
        own = explicit_steps(spec.set)
        if spec.start and own is None:
            raise ConfigError(f"{where}: rows.{name}.set: a starting row (start: true) needs train.steps=N")
        total, mine = total_steps(suite, name), own_steps(suite, name)
        if spec.start:
            if total >= suite.budget:
                raise ConfigError(f"{where}: rows.{name}: a starting model totals {total} "
                                  f"iterations, not less than the budget {suite.budget}")
            continue
        if mine <= 0:
            raise ConfigError(f"{where}: rows.{name}: its starting model {spec.init_from!r} already totals "
                              f"{total - mine} iterations, the whole budget {suite.budget}")
        if total != suite.budget:
            raise ConfigError(f"{where}: rows.{name}: totals {total} iterations ({mine} of its "
                              f"own{' + the models it starts from' if spec.init_from else ''}), the suite's "
                              f"budget is {suite.budget}")
