"""Subprocess for test_record's kill -9 test: writes alerts (and track history) into a record forever.

    python -m tests.groundlink.record_writer_helper DB SEED

Prints ``SENT <seq>`` (flushed) after each alert's commit, then marks it sent; in between it writes
decimated track samples and modes, so a kill lands in any kind of transaction.
"""

from __future__ import annotations

import sys

import numpy as np

from groundlink.alerts import RaisedBehaviour
from groundlink.record import Record


def main(db: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rec = Record(db, decimate_s=0.0, note=f"writer seed {seed}")
    t = float(rec.next_seq())
    print(f"RUN {rec.run_id}", flush=True)
    while True:
        t += 0.5
        tid = int(rng.integers(1, 6))
        raised = RaisedBehaviour(tid, t, "weaving", "worrying", 1.0, 2.0, 51.35, -1.99, {"n": int(tid)})
        with rec.transaction(durable=True):  # as groundlink.alerting writes them: one fsync'd commit
            alert = rec.write_alert(raised, rec.write_behaviour(raised, alerted=True))
        print(f"SENT {alert.seq}", flush=True)
        rec.mark_sent(alert.seq, ["test"])
        k = int(rng.integers(1, 20))
        ts = t + np.arange(k) * 0.01
        rec.add_track_samples(tid, ts, rng.normal(size=(k, 2)), rng.normal(size=(k, 2)))
        rec.add_modes(tid, ts, rng.integers(0, 9, k))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
