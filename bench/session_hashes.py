#!/usr/bin/env python3
"""Prints mesh, seed and state hash of each run in bench_session's JSON (stdin or a file): the
figures a change that must not change painting compares before and after."""
import json, sys
d = json.load(open(sys.argv[1]) if len(sys.argv) > 1 else sys.stdin)
for r in d["results"]:
    print(f'{r["state_hash"]}  seed {r.get("seed")}  {r["mesh"]}')
