#!/usr/bin/env python3
"""Times reading recordings whole with the Python `mcap` package (BENCHMARKS.md).

    python3 scripts/time_mcap_read.py FILE.mcap [FILE.mcap ...]

For each file: the indexed reader in file order and in log-time order, and the linear
(non-seeking) reader; the best of two passes each.
"""

import sys
import time

from mcap.reader import NonSeekingReader, make_reader

READERS = [
    ("indexed, file order", lambda f: make_reader(f).iter_messages(log_time_order=False)),
    ("indexed, log-time order", lambda f: make_reader(f).iter_messages()),
    ("linear", lambda f: NonSeekingReader(f).iter_messages()),
]

for path in sys.argv[1:]:
    for name, messages in READERS:
        best = float("inf")
        for _ in range(2):
            with open(path, "rb") as f:
                start = time.perf_counter()
                n = sum(1 for _ in messages(f))
                best = min(best, time.perf_counter() - start)
        print(f"{path} {name}: {n} messages in {best:.2f} s")
