"""Parse an NGSIM classic text file with pandas, the way Python pipelines load it.

Prints one JSON line: {"rows": N, "parse_s": seconds}. Only read_csv is timed
(interpreter start-up and `import pandas` are not).
"""
import json
import sys
import time

import pandas as pd

start = time.perf_counter()
frame = pd.read_csv(sys.argv[1], sep=r"\s+", header=None)
elapsed = time.perf_counter() - start
print(json.dumps({"rows": len(frame), "parse_s": elapsed}))
