"""Per-window means of a train job's actor episodes, as a Markdown table.

usage: episode_windows.py WINDOW_UPDATES NAME=JOB_DIR [NAME=JOB_DIR ...]

For each job (its work dir, e.g. hrl-data/jobs/job-1), reads every `actor-*/episodes.jsonl`
and the learner's `metrics.jsonl`, gives each episode the learner update at the time it
ended (the last learner record before it), and prints one row per window of WINDOW_UPDATES
updates: episodes, mean and std of the return, mean targets reached (box tasks) and
success (mazes), over the episodes that ended in it.
"""

import bisect
import glob
import json
import os
import statistics
import sys


def rows(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def windows(job_dir, width):
    learner = rows(os.path.join(job_dir, "learner", "metrics.jsonl"))
    times = [r["time"] for r in learner]
    steps = [r["step"] for r in learner]
    episodes = []
    for path in sorted(glob.glob(os.path.join(job_dir, "actor-*", "episodes.jsonl"))):
        episodes.extend(rows(path))
    out = {}
    for e in episodes:
        i = bisect.bisect_right(times, e["time"]) - 1
        update = steps[i] if i >= 0 else 0
        out.setdefault(update // width, []).append(e)
    return out


def mean(values):
    return statistics.mean(values) if values else float("nan")


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    width = int(sys.argv[1])
    print("| job | updates | episodes | return (mean ± std) | targets reached | success |")
    print("|---|---|---|---|---|---|")
    for spec in sys.argv[2:]:
        name, job_dir = spec.split("=", 1)
        for w, eps in sorted(windows(job_dir, width).items()):
            ret = [e["metric/return"] for e in eps]
            std = statistics.stdev(ret) if len(ret) > 1 else 0.0
            reached = mean([e["metric/targets_reached"] for e in eps if "metric/targets_reached" in e])
            success = mean([e["metric/success"] for e in eps if "metric/success" in e])
            print(f"| {name} | {w * width}-{(w + 1) * width} | {len(eps)} | "
                  f"{mean(ret):.0f} ± {std:.0f} | {reached:.2f} | {success:.2f} |")


if __name__ == "__main__":
    main()
