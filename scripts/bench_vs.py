"""Update time of this checkout against a base revision, built side by side, run interleaved.

    make bench-vs BASE=<rev> [PRESETS="tiny small"] [AGENTS="dreamerv3 director"]
                  [ROUNDS=3] [UPDATES=3] [BATCH=16x64]

Builds `cargo bench -p hrl-agent --bench train_step` twice: once from a detached worktree of
BASE (under ~/.cache/hrl/bench-worktrees/, kept for reuse; the binary is cached by commit) and
once from this checkout (with its uncommitted changes). Then, round after round, runs every
(preset, agent) with both binaries, alternating which goes first, so that a slow minute of a
shared machine hits both. Each run is one process: `train_step PRESET --agent A --updates N`
(one warm-up update, then N timed ones), whose "update ms" column is read.

Prints the matmul peak each binary measured, then one Markdown row per (preset, agent): the
median update ms of each side over the rounds, every round's pair, and the ratio base / this
(above 1: this checkout is faster). Writes the same table to OUT (default
target/bench-vs/<base>-vs-<head>.md) and every run's full report (phases, FLOP rates, share
of the matmul peak) beside it (`.raw.md`).
"""

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CACHE = Path.home() / ".cache" / "hrl"


def run(cmd, **kw):
    return subprocess.run(cmd, check=True, text=True, **kw)


def sha_of(rev):
    return run(["git", "rev-parse", rev], cwd=ROOT, capture_output=True).stdout.strip()


def build_bench(src: Path) -> Path:
    """Builds the train_step bench in `src` and returns its executable."""
    out = run(
        [
            "cargo", "bench", "-p", "hrl-agent", "--bench", "train_step", "--no-run",
            "--message-format=json",
        ],
        cwd=src,
        capture_output=True,
    ).stdout
    for line in out.splitlines():
        msg = json.loads(line)
        if msg.get("reason") == "compiler-artifact" and msg["target"]["name"] == "train_step":
            if msg.get("executable"):
                return Path(msg["executable"])
    sys.exit(f"bench-vs: no train_step executable in the build of {src}")


def base_binary(rev: str) -> Path:
    sha = sha_of(rev)
    cached = CACHE / "bench-bins" / f"train_step-{sha[:12]}"
    if cached.exists():
        print(f"[bench-vs] base {rev} = {sha[:12]}: cached binary {cached}", flush=True)
        return cached
    tree = CACHE / "bench-worktrees" / sha[:12]
    if not tree.exists():
        run(["git", "worktree", "add", "--detach", str(tree), sha], cwd=ROOT)
    # The build environment (libtorch, target dir) is the generated, untracked cargo config.
    (tree / ".cargo").mkdir(exist_ok=True)
    shutil.copy(ROOT / ".cargo" / "config.toml", tree / ".cargo" / "config.toml")
    print(f"[bench-vs] building base {rev} = {sha[:12]} in {tree}", flush=True)
    exe = build_bench(tree)
    cached.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(exe, cached)
    return cached


def head_binary() -> Path:
    print("[bench-vs] building this checkout", flush=True)
    exe = build_bench(ROOT)
    copy = CACHE / "bench-bins" / "train_step-head"
    copy.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(exe, copy)
    return copy


def update_ms(output: str, preset: str):
    """The update ms of `preset` in a train_step report, and the matmul peak."""
    peak = float(re.search(r"matmul peak \(1024\^3 loop\): ([0-9.]+)", output).group(1))
    header = None
    for line in output.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if "update ms" in cells:
            header = cells
        elif header and cells and cells[0] == preset:
            return float(cells[header.index("update ms")]), peak
    raise ValueError(f"no row for {preset} in:\n{output}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("base")
    ap.add_argument("--presets", default="tiny small")
    ap.add_argument("--agents", default="dreamerv3 director")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--batch", default="16x64")
    ap.add_argument("--out")
    args = ap.parse_args()

    base = base_binary(args.base)
    head = head_binary()
    base_sha = sha_of(args.base)[:12]
    dirty = run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True).stdout.strip()
    head_name = sha_of("HEAD")[:12] + ("+changes" if dirty else "")
    env = dict(os.environ)
    env.pop("OMP_NUM_THREADS", None)

    results = {}
    raw = []
    peaks = {"base": [], "this": []}
    jobs = [(p, a) for p in args.presets.split() for a in args.agents.split()]
    total = args.rounds * len(jobs) * 2
    done = 0
    for r in range(args.rounds):
        for preset, agent in jobs:
            order = [("base", base), ("this", head)]
            if r % 2:
                order.reverse()
            for side, exe in order:
                out = run(
                    [str(exe), preset, "--agent", agent, "--updates", str(args.updates),
                     "--batch", args.batch],
                    capture_output=True, env=env,
                ).stdout
                raw.append(f"## round {r + 1} {preset} {agent} {side}\n\n{out}")
                ms, peak = update_ms(out, preset)
                results.setdefault((preset, agent), {"base": [], "this": []})[side].append(ms)
                peaks[side].append(peak)
                done += 1
                print(f"[bench-vs] {done}/{total} round {r + 1} {preset} {agent} {side}: "
                      f"{ms:.0f} ms/update (peak {peak:.0f} GFLOP/s)", flush=True)

    lines = [
        f"train_step, batch {args.batch}, {args.updates} timed updates per run, "
        f"{args.rounds} interleaved rounds; base {args.base} = {base_sha}, this = {head_name}",
        "",
        f"fp32 matmul peak, median of runs: base {statistics.median(peaks['base']):.1f}, "
        f"this {statistics.median(peaks['this']):.1f} GFLOP/s",
        "",
        "| preset | agent | base ms (median) | this ms (median) | base / this | rounds (base, this) |",
        "|---|---|---|---|---|---|",
    ]
    for (preset, agent), sides in results.items():
        b, t = statistics.median(sides["base"]), statistics.median(sides["this"])
        pairs = ", ".join(f"{x:.0f}/{y:.0f}" for x, y in zip(sides["base"], sides["this"]))
        lines.append(f"| {preset} | {agent} | {b:.0f} | {t:.0f} | {b / t:.2f}x | {pairs} |")
    table = "\n".join(lines)
    print("\n" + table)
    out = Path(args.out) if args.out else ROOT / "target" / "bench-vs" / f"{base_sha}-vs-{head_name}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table + "\n")
    out.with_suffix(".raw.md").write_text("\n".join(raw))
    print(f"\n[bench-vs] table written to {out}, every run's report to {out.with_suffix('.raw.md')}")


if __name__ == "__main__":
    main()
