"""A campaign's output folder: shards as they finish, the results table, the summary, the plots.

::

    DIR/campaign.json        the spec's hash, runs, shard size (an output folder is one campaign's)
    DIR/spec.toml            a copy of the spec
    DIR/shards/NNNNNN.parquet  one per finished shard (written atomically: resume skips them)
    DIR/runs.parquet         every run, in run order (the contract: identical bytes whatever the
                             backend, the workers or the sharding)
    DIR/summary.json         percentiles of the metrics, failure rate with its 95 % Wilson interval
    DIR/summary.txt          the same for a person
    DIR/timing.json          wall seconds per shard (machine-dependent: kept out of the results)
    DIR/plots/tracking_cdf.png, DIR/plots/failure_map.png
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from sitl.runtime.participant import UserError
from tools.campaign.runs import METRIC_COLUMNS, ShardResult
from tools.campaign.spec import SEED_COLUMN, CampaignSpec

__all__ = ["OutputFolder", "columns", "to_table", "summarise", "wilson_interval", "plot", "PERCENTILES",
           "SUMMARY_METRICS", "worst_runs"]

PERCENTILES = (5, 25, 50, 75, 95, 99)
SUMMARY_METRICS = ("max_tracking_error_m", "mean_tracking_error_m", "flight_time_s", "saturated_fraction")
_TAIL = ("crashed", "failed", "min_separation_m", "error")
MAP_CELLS_FROM = 500
"""From this many runs the failure map shows the failure rate per cell instead of every run."""
_Z95 = 1.959963984540054


def columns(spec: CampaignSpec) -> list[str]:
    """The results' columns, in order."""
    return ["run", SEED_COLUMN, *spec.parameter_columns(), *METRIC_COLUMNS, *_TAIL]


def to_table(spec: CampaignSpec, rows: list[dict]):
    """A pyarrow table of ``rows`` with the campaign's columns and types, in the rows' order."""
    import pyarrow as pa

    types = {"run": pa.int64(), SEED_COLUMN: pa.int64(), "pattern": pa.string(), "model": pa.string(),
             "kappa": pa.string(), "law": pa.string(), "heading": pa.string(), "completed": pa.bool_(),
             "crashed": pa.bool_(), "failed": pa.bool_(), "waypoints": pa.int64(), "steps": pa.int64(),
             "error": pa.string()}
    cols = columns(spec)
    arrays = [pa.array([r[c] for r in rows], type=types.get(c, pa.float64())) for c in cols]
    return pa.Table.from_arrays(arrays, names=cols)


class OutputFolder:
    """The folder of one campaign; creating it for another campaign's spec is refused."""

    def __init__(self, path: str | Path, spec: CampaignSpec, spec_text: str) -> None:
        self.path = Path(path)
        self.spec = spec
        self.shards_dir = self.path / "shards"
        manifest = self.path / "campaign.json"
        if self.path.exists() and not self.path.is_dir():
            raise UserError(f"--out {self.path}: is a file, not a folder")
        if not self.path.parent.exists():
            raise UserError(f"--out {self.path}: folder {self.path.parent} does not exist")
        mine = {"spec_sha256": spec.text_hash, "runs": spec.runs, "shard_size": spec.shard_size}
        if manifest.exists():
            try:
                theirs = json.loads(manifest.read_text())
            except (OSError, ValueError):
                raise UserError(f"--out {self.path}: campaign.json is unreadable; use another folder") from None
            if theirs != mine:
                raise UserError(f"--out {self.path} holds another campaign (a different spec or base "
                                "configuration); give a new folder")
        elif self.path.exists() and any(self.path.iterdir()):
            raise UserError(f"--out {self.path}: folder is not empty and holds no campaign; give a new folder")
        self.shards_dir.mkdir(parents=True, exist_ok=True)
        (self.path / "plots").mkdir(exist_ok=True)
        _atomic_write(self.path / "spec.toml", spec_text.encode("utf-8"))
        _atomic_write(manifest, json.dumps(mine, indent=2).encode("utf-8"))

    # -- shards ---------------------------------------------------------------------------
    def shard_runs(self) -> dict[int, list[int]]:
        """Every shard's runs: shard i holds runs [i * size, min((i + 1) * size, runs))."""
        size, n = self.spec.shard_size, self.spec.runs
        return {i: list(range(i * size, min((i + 1) * size, n))) for i in range((n + size - 1) // size)}

    def _shard_path(self, shard: int) -> Path:
        return self.shards_dir / f"{shard:06d}.parquet"

    def done_shards(self) -> set[int]:
        """Shards already written (a resumed campaign skips them)."""
        done = set()
        for p in self.shards_dir.glob("*.parquet"):
            if p.stem.isdigit():
                done.add(int(p.stem))
        return done

    def write_shard(self, result: ShardResult) -> None:
        import pyarrow.parquet as pq

        tmp = self._shard_path(result.shard).with_suffix(".tmp")
        pq.write_table(to_table(self.spec, result.rows), tmp)
        os.replace(tmp, self._shard_path(result.shard))
        timing = self.path / "timing.json"
        data = json.loads(timing.read_text()) if timing.exists() else {}
        data[str(result.shard)] = result.wall_s
        _atomic_write(timing, json.dumps(data, indent=0, sort_keys=True).encode())

    def assemble(self):
        """Every shard into ``runs.parquet`` (run order); the table."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        parts = [pq.read_table(self._shard_path(i)) for i in sorted(self.shard_runs())]
        table = pa.concat_tables(parts).combine_chunks()
        order = np.argsort(np.asarray(table.column("run")), kind="stable")
        table = table.take(pa.array(order))
        if table.num_rows != self.spec.runs or np.any(np.asarray(table.column("run")) != np.arange(self.spec.runs)):
            raise RuntimeError(f"{self.path}: the shards hold {table.num_rows} runs, expected {self.spec.runs}")
        tmp = self.path / "runs.parquet.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.path / "runs.parquet")
        return table

    def write_summary(self, summary: dict) -> str:
        _atomic_write(self.path / "summary.json", (json.dumps(summary, indent=2, sort_keys=True) + "\n").encode())
        text = format_summary(summary)
        _atomic_write(self.path / "summary.txt", text.encode())
        return text


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def wilson_interval(failures: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion (95 % by default): right at 0 and n, unlike the normal one."""
    if n == 0:
        return (0.0, 1.0)
    p = failures / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarise(spec: CampaignSpec, table) -> dict:
    """Percentiles of the metrics (over runs that flew), failure rate and its interval, the worst runs."""
    n = table.num_rows
    failed = np.asarray(table.column("failed"))
    out = {"runs": n, "completed": int(np.sum(np.asarray(table.column("completed")))),
           "crashed": int(np.sum(np.asarray(table.column("crashed")))), "failed": int(failed.sum()),
           "refused_configurations": int(sum(1 for e in table.column("error").to_pylist() if e)),
           "failure_rate": float(failed.mean()) if n else math.nan,
           "failure_rate_95ci": list(wilson_interval(int(failed.sum()), n)),
           "mission": {"pattern": spec.mission.pattern, "speed_m_s": spec.mission.speed_m_s,
                       "size_m": spec.mission.size_m}, "seed": spec.seed, "metrics": {}}
    for name in SUMMARY_METRICS:
        values = np.asarray(table.column(name), dtype=np.float64)
        values = values[np.isfinite(values)]
        if len(values):
            out["metrics"][name] = {"mean": float(values.mean()), "max": float(values.max()),
                                    **{f"p{q}": float(np.percentile(values, q)) for q in PERCENTILES}}
    out["worst_runs"] = worst_runs(table, 10)
    return out


def worst_runs(table, k: int) -> list[int]:
    """The ``k`` worst runs that flew (a refused draw has no flight to re-fly): failed ones first, then by
    largest max tracking error (NaN worst), run order on ties."""
    flew = np.asarray(table.column("error").to_pylist(), dtype=object) == ""
    failed = np.asarray(table.column("failed"))[flew]
    err = np.asarray(table.column("max_tracking_error_m"), dtype=np.float64)[flew]
    err = np.where(np.isfinite(err), err, np.inf)
    runs = np.asarray(table.column("run"))[flew]
    order = np.lexsort((runs, -err, ~failed))
    return [int(r) for r in runs[order[:k]]]


def format_summary(s: dict) -> str:
    lo, hi = s["failure_rate_95ci"]
    lines = [f"{s['runs']} runs of {s['mission']['pattern']} at {s['mission']['speed_m_s']:g} m/s: "
             f"{s['completed']} completed, {s['crashed']} crashed, {s['failed']} failed"
             + (f" ({s['refused_configurations']} drawn configurations refused)" if s["refused_configurations"] else ""),
             f"failure rate {100 * s['failure_rate']:.2f} % (95 % CI {100 * lo:.2f}..{100 * hi:.2f} %, Wilson)"]
    header = "  ".join(f"{'p' + str(q):>8}" for q in PERCENTILES)
    lines.append(f"{'metric':<24}{'mean':>8}  {header}  {'max':>8}")
    for name, m in s["metrics"].items():
        lines.append(f"{name:<24}{m['mean']:8.4f}  " + "  ".join(f"{m[f'p{q}']:8.4f}" for q in PERCENTILES)
                     + f"  {m['max']:8.4f}")
    lines.append("worst runs: " + ", ".join(str(r) for r in s["worst_runs"]))
    return "\n".join(lines) + "\n"


def plot(spec: CampaignSpec, table, folder: Path) -> list[Path]:
    """The CDF of the tracking errors and, if the spec names two columns, the failure map; the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    meta = {"Software": None}  # no version string: the same results give the same bytes
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    spread = []
    for name, label in (("max_tracking_error_m", "max"), ("mean_tracking_error_m", "mean")):
        v = np.sort(np.asarray(table.column(name), dtype=np.float64))
        v = v[np.isfinite(v)]
        if len(v):
            ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=f"{label} tracking error")
            spread += [v[0], v[-1]]
    if spread and min(spread) > 0 and max(spread) / min(spread) > 20:
        ax.set_xscale("log")  # errors over decades: a linear axis would squeeze the good runs into a line
    ax.set_xlabel("tracking error (m)")
    ax.set_ylabel("fraction of runs")
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    failed = np.asarray(table.column("failed"))
    ax.set_title(f"{table.num_rows} runs of {spec.mission.pattern} at {spec.mission.speed_m_s:g} m/s; "
                 f"{int(failed.sum())} failed")
    path = folder / "tracking_cdf.png"
    fig.tight_layout()
    fig.savefig(path, metadata=meta)
    plt.close(fig)
    written.append(path)
    if spec.failure_map is not None:
        cx, cy = spec.failure_map
        x = np.asarray(table.column(cx), dtype=np.float64)
        y = np.asarray(table.column(cy), dtype=np.float64)
        fig, ax = plt.subplots(figsize=(7.5, 5), dpi=110)
        ok = ~failed
        bins = 16
        if len(x) >= MAP_CELLS_FROM:  # many runs: the failure rate per cell says more than the points
            xe = np.linspace(np.nanmin(x), np.nanmax(x), bins + 1)
            ye = np.linspace(np.nanmin(y), np.nanmax(y), bins + 1)
            total, _, _ = np.histogram2d(x, y, bins=(xe, ye))
            bad, _, _ = np.histogram2d(x[failed], y[failed], bins=(xe, ye))
            with np.errstate(invalid="ignore", divide="ignore"):
                rate = np.where(total > 0, bad / total, np.nan)
            mesh = ax.pcolormesh(xe, ye, rate.T, cmap="Reds", vmin=0, vmax=1)
            fig.colorbar(mesh, ax=ax, label="failure rate per cell")
            ax.set_title(f"failure rate over the drawn parameters ({int(failed.sum())} of {len(x)} runs failed)")
        else:
            ax.scatter(x[ok], y[ok], s=10, c="tab:blue", alpha=0.6, linewidths=0, label=f"flew ({int(ok.sum())})")
            ax.scatter(x[failed], y[failed], s=18, c="tab:red", marker="x", label=f"failed ({int(failed.sum())})")
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
            ax.set_title("failures over the drawn parameters")
        ax.set_xlabel(cx)
        ax.set_ylabel(cy)
        path = folder / "failure_map.png"
        fig.tight_layout()
        fig.savefig(path, metadata=meta)
        plt.close(fig)
        written.append(path)
    return written
