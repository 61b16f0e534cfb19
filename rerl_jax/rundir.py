"""The run directory: config with provenance, metrics (jsonl, csv, TensorBoard), snapshots.

    runs/<env>-<method>-<YYYYmmdd-HHMMSS>/
      config.json      {"config": TrainConfig as a dict, "provenance": {...}, "extra": {...}}
      metrics.jsonl    one JSON object per chunk (NaN written as null)
      metrics.csv      the same rows; the header grows (the file is rewritten) when a new
                       column appears, so a column first seen in a later row is never lost
      tb/              TensorBoard event files (tensorboardX), x axis = env steps
      checkpoints/     orbax checkpoints of the runner state (rerl_jax.checkpoint)
      snapshots/       chunk_NNNNNN.npz: the chunk's last goal proposal and eval per goal
      plots/           PNGs (rerl_jax.plots)

docs/RUNS.md describes every file. `RunDir` is used by `rerl-jax train`, the eval / play /
plot commands and by sweeps (one RunDir per grid point).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from rerl_jax.config import ConfigError, TrainConfig, config_from_dict

CONFIG = "config.json"
METRICS_JSONL = "metrics.jsonl"
METRICS_CSV = "metrics.csv"
TB_DIR = "tb"
CHECKPOINT_DIR = "checkpoints"
SNAPSHOT_DIR = "snapshots"
PLOT_DIR = "plots"
RUNS_ROOT = Path("runs")
PACKAGES = ("jax", "jaxlib", "flax", "optax", "brax", "mujoco", "mujoco-mjx",
            "orbax-checkpoint", "numpy", "rerl_jax")


def default_run_dir(cfg: TrainConfig) -> Path:
    """runs/<env>-<method>-<YYYYmmdd-HHMMSS> (relative to the current directory)."""
    return RUNS_ROOT / f"{cfg.env}-{cfg.method}-{time.strftime('%Y%m%d-%H%M%S')}"


def config_to_dict(cfg: TrainConfig) -> dict:
    """TrainConfig as plain JSON-able values (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def flatten_dict(values: dict, prefix: str = "") -> dict:
    """{"hp": {"beta": 1}} -> {"hp.rerl.beta": 1}: nested config sections as dotted names."""
    out = {}
    for name, value in values.items():
        if isinstance(value, dict):
            out.update(flatten_dict(value, f"{prefix}{name}."))
        else:
            out[prefix + name] = value
    return out


def config_from_json(values: dict) -> TrainConfig:
    """Inverse of `config_to_dict`; unknown fields are a ConfigError."""
    return config_from_dict(values, TrainConfig(), CONFIG)


def provenance(argv: list[str] | None) -> dict:
    """Where and how a run was made: git commit, package versions, device, command line."""
    root = Path(__file__).resolve().parents[1]
    out: dict = {"created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                 "command": list(sys.argv if argv is None else argv),
                 "cwd": os.getcwd(), "python": sys.version.split()[0],
                 "host": platform.node(), "platform": platform.platform()}
    out["git_commit"], out["git_dirty"] = None, None  # None: not a git checkout / no git
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10)
        if commit.returncode == 0:
            out["git_commit"] = commit.stdout.strip()
            out["git_dirty"] = bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    out["packages"] = versions
    try:
        import jax  # noqa: PLC0415

        device = jax.devices()[0]
        out["device"] = {"platform": device.platform, "kind": device.device_kind,
                         "count": jax.device_count()}
    except Exception as err:  # noqa: BLE001  (provenance never stops a run)
        out["device"] = {"error": str(err)}
    return out


def _clean(value):
    """JSON-safe scalar: numpy/jax scalars to Python, NaN/inf to None (strict JSON)."""
    if isinstance(value, (np.generic, np.ndarray)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _read_jsonl(path: Path) -> list[dict]:
    rows = []
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break  # a line cut short by kill -9: everything before it is good
        rows.append({k: float("nan") if v is None else v for k, v in row.items()})
    return rows


class RunDir:
    """One run's directory. Create with `RunDir.create`, reopen with `RunDir.open`."""

    def __init__(self, path: Path, meta: dict):
        self.path = Path(path)
        self.meta = meta  # the parsed config.json
        self._tb = None
        self._tb_purge_step: int | None = None
        self._csv_columns: list[str] | None = None
        self.created = False  # `create` made the directory itself

    # --- making and finding runs ------------------------------------------------------------

    @classmethod
    def create(cls, path, cfg: TrainConfig, *, argv: list[str] | None = None,
               extra: dict | None = None) -> RunDir:
        """Create the directory and write config.json (full config + provenance + extra).

        Refuses a non-empty directory; an unwritable place is a ConfigError. If writing
        fails half-way, what this call created is removed again.
        """
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise ConfigError(f"run directory {path} is not empty; give a new --run-dir "
                              "(or --resume it)")
        made = not path.exists()
        meta = {"config": config_to_dict(cfg), "provenance": provenance(argv),
                "extra": dict(extra or {})}
        try:
            path.mkdir(parents=True, exist_ok=True)
            _atomic_write(path / CONFIG, json.dumps(meta, indent=2) + "\n")
        except OSError as err:
            if made:
                shutil.rmtree(path, ignore_errors=True)
            raise ConfigError(f"cannot write run directory {path}: "
                              f"{err.strerror or err}") from None
        run = cls(path, meta)
        run.created = made
        return run

    def remove(self) -> None:
        """Delete what `create` made (setup failed): the directory if it made it, else the
        files in it."""
        self.close()
        if self.created:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        for child in self.path.iterdir():
            if child.is_dir():
                shutil.rmtree(child, ignore_errors=True)
            else:
                child.unlink(missing_ok=True)

    @classmethod
    def open(cls, path) -> RunDir:
        """An existing run directory; ConfigError if `path` holds no readable config.json."""
        path = Path(path)
        if not path.is_dir():
            raise ConfigError(f"{path} is not a run directory (no such directory)")
        try:
            meta = json.loads((path / CONFIG).read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path} is not a run directory (no {CONFIG})") from None
        except (OSError, json.JSONDecodeError) as err:
            raise ConfigError(f"{path / CONFIG} is unreadable: {err}") from None
        if not isinstance(meta, dict) or "config" not in meta:
            raise ConfigError(f"{path / CONFIG} is not a rerl_jax run config (no 'config')")
        run = cls(path, meta)
        run.config()  # fails now, not later, on a config this version cannot read
        return run

    def config(self) -> TrainConfig:
        """The run's TrainConfig, parsed back from config.json."""
        try:
            return config_from_json(self.meta["config"])
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{self.path / CONFIG}: {err}") from None

    @property
    def extra(self) -> dict:
        return self.meta.get("extra", {})

    def update_extra(self, **values) -> None:
        """Merge values into config.json's "extra" (atomically rewritten)."""
        self.meta.setdefault("extra", {}).update(values)
        _atomic_write(self.path / CONFIG, json.dumps(self.meta, indent=2) + "\n")

    def subdir(self, name: str) -> Path:
        out = self.path / name
        out.mkdir(exist_ok=True)
        return out

    # --- metrics -----------------------------------------------------------------------------

    def log(self, row: dict) -> None:
        """Append one row to metrics.jsonl, metrics.csv and TensorBoard."""
        row = {k: _clean(v) for k, v in row.items()}
        with open(self.path / METRICS_JSONL, "a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
        self._log_csv(row)
        self._log_tensorboard(row)

    def rows(self) -> list[dict]:
        """The metric rows written so far (null read back as NaN)."""
        return _read_jsonl(self.path / METRICS_JSONL)

    def truncate(self, chunks: int) -> None:
        """Keep only rows with `chunk <= chunks` (resume from a checkpoint at that chunk):
        metrics files rewritten, TensorBoard told to drop later steps, later snapshots gone."""
        rows = [r for r in self.rows() if r.get("chunk", 0) <= chunks]
        cleaned = [{k: _clean(v) for k, v in r.items()} for r in rows]
        _atomic_write(self.path / METRICS_JSONL, "".join(json.dumps(r) + "\n" for r in cleaned))
        self._rewrite_csv(cleaned)
        last_step = int(rows[-1].get("env_steps", 0)) if rows else 0
        self._tb_purge_step = last_step + 1
        snapshots = self.path / SNAPSHOT_DIR
        if snapshots.is_dir():
            for file in snapshots.glob("chunk_*.npz"):
                # A later chunk's snapshot, or one that a killed run left half-written
                # (chunk_N.tmp.npz, see save_snapshot): both are redone or never were.
                if ".tmp" in file.name or int(file.stem.split("_")[1]) > chunks:
                    file.unlink()

    def _log_csv(self, row: dict) -> None:
        path = self.path / METRICS_CSV
        if self._csv_columns is None and path.exists():
            with open(path, newline="") as f:
                self._csv_columns = next(csv.reader(f), None)
        if self._csv_columns is None or not set(row) <= set(self._csv_columns):
            # New columns: rewrite the whole file with the grown header.
            self._rewrite_csv([{k: _clean(v) for k, v in r.items()} for r in self.rows()])
            return
        with open(path, "a", newline="") as f:
            csv.DictWriter(f, self._csv_columns, restval="").writerow(
                {k: "" if v is None else v for k, v in row.items()})

    def _rewrite_csv(self, rows: list[dict]) -> None:
        columns: list[str] = []
        for r in rows:
            columns += [k for k in r if k not in columns]
        lines = [columns] + [["" if r.get(c) is None else r.get(c) for c in columns]
                             for r in rows]
        tmp = self.path / (METRICS_CSV + ".tmp")
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(lines)
        os.replace(tmp, self.path / METRICS_CSV)
        self._csv_columns = columns

    def _log_tensorboard(self, row: dict) -> None:
        if self._tb is None:
            try:
                from tensorboardX import SummaryWriter  # noqa: PLC0415
            except ImportError:  # TensorBoard is optional; jsonl / csv carry the same
                self._tb = False
                return
            self._tb = SummaryWriter(str(self.path / TB_DIR), purge_step=self._tb_purge_step,
                                     flush_secs=30)
        if self._tb is False:
            return
        step = int(row.get("env_steps", row.get("chunk", 0)) or 0)
        for name, value in row.items():
            if name not in ("chunk", "env_steps") and isinstance(value, (int, float)):
                self._tb.add_scalar(name, value, global_step=step)
        self._tb.flush()

    # --- snapshots ---------------------------------------------------------------------------

    def save_snapshot(self, chunk: int, arrays: dict) -> Path:
        """snapshots/chunk_NNNNNN.npz with the given arrays (atomic)."""
        out = self.subdir(SNAPSHOT_DIR) / f"chunk_{chunk:06d}.npz"
        tmp = out.with_name(out.stem + ".tmp.npz")
        np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, out)
        return out

    def snapshots(self) -> list[tuple[int, dict]]:
        """(chunk, arrays) of every snapshot, by chunk."""
        folder = self.path / SNAPSHOT_DIR
        out = []
        for file in sorted(folder.glob("chunk_*.npz")) if folder.is_dir() else []:
            if ".tmp" in file.name:
                continue
            try:
                with np.load(file) as data:
                    out.append((int(file.stem.split("_")[1]), dict(data)))
            except (OSError, ValueError):
                continue  # unreadable snapshot (cut short): skip it, plots need not fail
        return out

    def close(self) -> None:
        if self._tb:
            self._tb.close()
        self._tb = None

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
