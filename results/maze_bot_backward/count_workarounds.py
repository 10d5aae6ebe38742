"""Which skill patterns fill the base runs' top candidates? (numbers in README.md)

Skills: 0 forward, 1 backward, 2 turn left. Reads runs/base/seed*/events.jsonl (the detector's
top-5 candidates of every iteration) and counts, over iterations 40-79, the candidates holding
three turn-lefts in a row and those holding a turn left next to a backward.

    python results/maze_bot_backward/count_workarounds.py
"""

import json
from pathlib import Path


def contains(seq: list[int], pattern: list[int]) -> bool:
    return any(seq[i:i + len(pattern)] == pattern for i in range(len(seq) - len(pattern) + 1))


totals = {"candidates": 0, "three_lefts": 0, "left_then_back": 0, "top1": 0, "top1_left_back": 0}
for events in sorted(Path(__file__).parent.glob("runs/base/seed*/events.jsonl")):
    records = [json.loads(line) for line in events.read_text().splitlines() if line.strip()]
    tops = [r["top"] for r in records if r["event"] == "candidates" and r["iteration"] >= 40]
    cands = [c["skills"] for top in tops for c in top]
    firsts = [top[0]["skills"] for top in tops if top]
    row = {
        "candidates": len(cands),
        "three_lefts": sum(contains(s, [2, 2, 2]) for s in cands),
        "left_then_back": sum(contains(s, [2, 1]) for s in cands),
        "top1": len(firsts),
        "top1_left_back": sum(contains(s, [2, 1]) or contains(s, [1, 2]) for s in firsts),
    }
    print(events.parent.name, row)
    for k, v in row.items():
        totals[k] += v
print("all", totals)
