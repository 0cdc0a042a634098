"""The training logs: ``episodes.csv`` (one row per finished episode, the learning curve of
Fig. 2) and ``evals.csv`` (one row per periodic evaluation), written by
:func:`formation_np.training.harness.train` and read back by the figures, the ablation and the study.

A log's header is written when the run starts; a resumed run cuts its logs back to the
checkpoint it resumes from (so no row appears twice) and appends. A line cut short by a kill is
skipped when reading. Never written through a symlink.
"""
from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from formation_np import cli

EPISODE_COLUMNS = ["episode", "transitions", "reward", "collided"]


def read_log(path) -> list[dict]:
    """Rows of a training log (``episodes.csv`` or ``evals.csv``) as dicts of strings.

    ValueError if the file has no header row (its first line holds numbers, e.g. a log whose
    run was stopped before it wrote the header), instead of silently taking the first data row
    for the column names."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        if "transitions" not in header or any(_is_number(h) for h in header):
            raise ValueError(f"{path} has no header row (its first line is {','.join(header)[:80]!r}); "
                             "it is not a training log")
        rows = []
        for row in reader:
            if len(row) != len(header):          # a line cut short by a kill
                continue
            rows.append(dict(zip(header, row)))
    return rows


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def episode_rewards(path) -> np.ndarray:
    """The episode rewards of an ``episodes.csv`` (the learning curve of Fig. 2)."""
    return np.array([float(row["reward"]) for row in read_log(path)])


class CsvLog:
    """A CSV log whose header is written once, when the log is created, and checked when a
    resumed run appends to it. Never written through a symlink.

    ``resume_at``: None starts a new log (truncating an old one); an int keeps the complete rows
    of the existing log whose ``transitions`` <= resume_at (rows written after the checkpoint
    the run resumes from would otherwise appear twice), rewritten atomically, then appends;
    ``kept`` is how many it kept."""

    def __init__(self, path: Path, columns: list, resume_at: int | None = None):
        self.path, self.columns = Path(path), list(columns)
        self.kept = 0                    # the rows kept from an existing log (resume_at)
        if resume_at is not None and self.path.exists():
            self._cut_back(resume_at)
            self.file = cli.open_nofollow(self.path, "a")
            self.writer = csv.writer(self.file)
        else:
            self.file = cli.open_nofollow(self.path, "w")
            self.writer = csv.writer(self.file)
            self.writer.writerow(self.columns)
            self.file.flush()

    def _cut_back(self, resume_at: int) -> None:
        if self.path.is_symlink():
            raise ValueError(f"{self.path} is a symlink; refusing to write through it (remove it)")
        try:
            with open(self.path, newline="") as f:
                lines = list(csv.reader(f))
        except (UnicodeDecodeError, csv.Error) as e:
            raise ValueError(f"{self.path} is not a CSV log of a run ({e}); restore it or use "
                             "another --out") from None
        if not lines or lines[0] != self.columns:
            raise ValueError(f"{self.path} has the columns {lines[0] if lines else []}, this run writes "
                             f"{self.columns}: not a log of this run (use another --out)")
        t = self.columns.index("transitions")
        keep = [row for row in lines[1:] if len(row) == len(self.columns)     # drops a cut-off line
                and _is_number(row[t]) and float(row[t]) <= resume_at]
        self.kept = len(keep)
        tmp = self.path.parent / f".{self.path.name}.{os.getpid()}.tmp.csv"
        with cli.open_nofollow(tmp, "w") as f:
            csv.writer(f).writerows([self.columns] + keep)
        os.replace(tmp, self.path)

    def write(self, row: list) -> None:
        self.writer.writerow(row)

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.file.close()

