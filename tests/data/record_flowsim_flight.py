"""Record the flowsim flight that ``tests/companion/test_retrain_*`` read.

One lockstep flight of the companion against a flowsim started for it (as
``harness.lockstep`` flies them), without feedforward, recording what the
companion's daemon records on a vehicle: the dataset CSV and the ``.tlog`` of
both directions. Flowsim's own log (the residual it applied) is merged into
the CSV as ``residual_true_N``, so a test can compare the residual a retrain
reconstructs from the tlog with the truth. Lockstep makes it repeat exactly:

    python -m tests.data.record_flowsim_flight --out tests/data

writes ``flowsim-confined.tlog.xz`` and ``flowsim-confined.csv.xz`` (+
``flowsim-confined.csv.meta.json``): xz-compressed (a third of the size);
the tests decompress them into their temporary folder.
"""
from __future__ import annotations

import argparse
import lzma
import math
import shutil
import tempfile
from pathlib import Path

from companion.flight import Flight, FlightConfig, Phase
from companion.link import VehicleLink
from companion.predictors import make_predictor
from companion.trajectory import band_above_home, make_trajectory
from flightcore.dataset import DatasetWriter, read as read_dataset
from harness.metrics import merge_truth_columns
from harness.sitl import FlowsimProcess


def record(out_dir: Path, scene: str = "confined", duration_s: float = 12.0, seed: int = 0) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    z0, z1 = band_above_home(scene)
    traj = make_trajectory("multisine", z0, z1, duration_s, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        tlog = Path(tmp) / f"flowsim-{scene}.tlog"
        csv = Path(tmp) / f"flowsim-{scene}.csv"
        fs = FlowsimProcess(scene, lockstep=True, speed=0.0, seed=seed, log_dir=Path(tmp) / "flowsim")
        raw = Path(tmp) / "companion.csv"
        with fs:
            link = VehicleLink(fs.endpoint, tlog_path=str(tlog))
            try:
                flight = Flight(link, traj, make_predictor("none"), FlightConfig(feedforward=False, stale_s=math.inf),
                                dataset_path=raw, meta={"scene": scene, "seed": seed, "trajectory": "multisine",
                                                        "recorded_by": "tests/data/record_flowsim_flight.py"})
                res = flight.run(timeout_s=600.0)
            finally:
                link.close()
        if res.phase is not Phase.DONE:
            raise SystemExit(f"the flight did not complete: {res.phase.value} ({res.reason})")
        ds = read_dataset(raw)
        truth = fs.log_file()
        cols = dict(ds.columns)
        if truth is not None:
            merge_truth_columns(cols, read_dataset(truth).columns)
        with DatasetWriter(csv, meta=ds.meta, columns=list(cols)) as w:
            for k in range(len(ds)):
                w.write({c: float(v[k]) for c, v in cols.items()})
        out = []
        for f in (tlog, csv):
            dest = out_dir / (f.name + ".xz")
            dest.write_bytes(lzma.compress(f.read_bytes(), preset=9))
            out.append(dest)
        shutil.copy(Path(str(csv) + ".meta.json"), out_dir / (csv.name + ".meta.json"))
    return tuple(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent)
    ap.add_argument("--scene", default="confined")
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    for p in record(a.out, a.scene, a.duration, a.seed):
        print(p, p.stat().st_size, "bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
