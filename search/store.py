"""Parquet results of a study: a dataset of trials and one of episodes, one part file a trial.

Each finished trial writes ``trials/part-<trial>.parquet`` and
``episodes/part-<trial>.parquet`` through a temporary name and an atomic rename, so a
crash leaves no half-written file, and a trial's rows exist exactly once (a retried
trial has a new number). Readers take the folder as a dataset (pandas, pyarrow, DuckDB).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from roach_design.core.design import FIELD_PATHS, field_info
from roach_design.evaluation.evaluate import EPISODE_SCHEMA, STATES

# The machine a row was measured on (``policies.checkpoint.trained_on``): the same seed gives
# the same trials on one machine class, not on every one (README "Reproducing a number"), and
# a distributed study's workers may run on several.
MACHINE_COLUMNS = ("machine_cpu", "machine_numpy_simd", "machine_openblas_core", "machine_numpy", "machine_mujoco",
                   "machine_torch", "machine_torch_threads", "machine_torch_cpu_capability")
MACHINE_FIELDS = [(c, pa.int64() if c == "machine_torch_threads" else pa.string()) for c in MACHINE_COLUMNS]


def machine_columns(record: dict[str, Any]) -> dict[str, Any]:
    """A machine record as row values: lists joined by commas, the keys prefixed once."""
    values = {col: record.get(col.removeprefix("machine_")) for col in MACHINE_COLUMNS}
    return {col: ",".join(v) if isinstance(v, list) else v if v is None or isinstance(v, int) else str(v)
            for col, v in values.items()}


def machine_text(columns: dict[str, Any]) -> str:
    """One machine as a report and a build sheet write it, from its ``machine_columns``."""
    c = columns
    simd = str(c["machine_numpy_simd"]).replace(",", ", ")
    return (f"{c['machine_cpu']}: numpy {c['machine_numpy']} (SIMD {simd}, OpenBLAS {c['machine_openblas_core']}), "
            f"MuJoCo {c['machine_mujoco']}, torch {c['machine_torch']} ({c['machine_torch_cpu_capability']}, "
            f"{c['machine_torch_threads']} threads)")


def _param_type(path: str) -> pa.DataType:
    f = field_info(path)
    if "choices" in f.metadata:
        return pa.string()
    if "min" not in f.metadata:
        return pa.bool_()
    return pa.float64()


TRIAL_SCHEMA = pa.schema(
    [("trial", pa.int64()), ("state", pa.string()), ("pruned", pa.bool_()), ("fail_reason", pa.string()),
     ("design_hash", pa.string()), ("success_rate", pa.float64()), ("ci_low", pa.float64()), ("ci_high", pa.float64()),
     ("secondary", pa.float64())]
    + [(f"outcome_{s.lower().replace(' ', '_')}", pa.float64()) for s in STATES]
    + [("build_s", pa.float64()), ("finetune_s", pa.float64()), ("eval_s", pa.float64()), ("total_s", pa.float64()),
       ("worker", pa.string())]
    + [(p, _param_type(p)) for p in FIELD_PATHS]
    + MACHINE_FIELDS
)
EPISODE_ROWS_SCHEMA = pa.schema([("trial", pa.int64()), *EPISODE_SCHEMA])


def _atomic_write(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


class ResultStore:
    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.trials_dir = self.root / "trials"
        self.episodes_dir = self.root / "episodes"

    def write_trial(self, row: dict[str, Any], episodes: pa.Table | None = None) -> None:
        number = int(row["trial"])
        full = {name: row.get(name) for name in TRIAL_SCHEMA.names}
        _atomic_write(pa.Table.from_pylist([full], schema=TRIAL_SCHEMA), self.trials_dir / f"part-{number:06d}.parquet")
        if episodes is not None and episodes.num_rows:
            trial_col = pa.array([number] * episodes.num_rows, pa.int64())
            table = pa.Table.from_arrays([trial_col, *episodes.columns], schema=EPISODE_ROWS_SCHEMA)
            _atomic_write(table, self.episodes_dir / f"part-{number:06d}.parquet")

    def drop_trial(self, number: int) -> None:
        """Remove a trial's rows: another worker retried it under a new number."""
        for folder in (self.trials_dir, self.episodes_dir):
            (folder / f"part-{number:06d}.parquet").unlink(missing_ok=True)

    def read_trials(self) -> pa.Table:
        return _read(self.trials_dir, TRIAL_SCHEMA)

    def read_episodes(self) -> pa.Table:
        return _read(self.episodes_dir, EPISODE_ROWS_SCHEMA)


def _read(folder: Path, schema: pa.Schema) -> pa.Table:
    files = sorted(str(p) for p in folder.glob("part-*.parquet")) if folder.exists() else []
    if not files:
        return schema.empty_table()
    return pa.concat_tables([pq.read_table(f, schema=schema) for f in files])
