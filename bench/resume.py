"""SIGKILL at a random frame, then ``clpfpso track --resume``: byte-identical to the uninterrupted run? (issue 13)

  python bench/resume.py [--trials 20] [--frames 30] [--algorithm pfpso] [--seed 0] [--device SPEC]

One uninterrupted run of a synthetic walk, then ``--trials`` runs each killed with SIGKILL once a random
number of frames (drawn from ``--seed``) is on disk and resumed (once more if a resumed run is killed too, it
is not: one kill per trial); every trial's poses.csv and states.csv are compared byte for byte with the
uninterrupted run's.  Writes bench/results/resume-<device>.json and .md.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import common  # noqa: F401  (puts the checkout on sys.path)
from common import RESULTS, device_slug, environment, save_json, sequence


def cmd(seq, out, algorithm, device, *extra):
    c = [sys.executable, "-c", "import sys; from clpfpso.cli import main; sys.exit(main(sys.argv[1:]))", "track",
         str(seq), "--out", str(out), "--algorithm", algorithm, "--particles", "48", "--iterations", "4",
         "--width", "160", "--no-overlays", "--seed", "5", "--snapshot-every", "5", *extra]
    return c + (["--device", device] if device else [])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--algorithm", default="pfpso")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default=None)
    args = ap.parse_args(argv)
    import clpfpso
    dev = clpfpso.open_device(args.device)
    seq = sequence("walk", args.frames, 320, 180, seed=2, video=False)
    env = dict(os.environ, PYTHONPATH=str(common.ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    work = Path(tempfile.mkdtemp(prefix="clpfpso-resume-"))
    rng = np.random.default_rng(args.seed)
    try:
        ref = work / "ref"
        subprocess.run(cmd(seq, ref, args.algorithm, args.device), env=env, check=True, capture_output=True)
        want = {f: (ref / f).read_bytes() for f in ("poses.csv", "states.csv")}
        rows = []
        for t in range(args.trials):
            out = work / f"t{t}"
            kill_at = int(rng.integers(1, args.frames))
            p = subprocess.Popen(cmd(seq, out, args.algorithm, args.device), env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
            log = out / "frames.jsonl"
            while p.poll() is None:
                if log.exists() and log.read_text().count("\n") >= kill_at:
                    p.send_signal(signal.SIGKILL)
                    break
                time.sleep(0.01)
            p.wait()
            done = log.read_text().count("\n") if log.exists() else 0
            r = subprocess.run(cmd(seq, out, args.algorithm, args.device, "--resume"), env=env, capture_output=True)
            same = r.returncode == 0 and all((out / f).read_bytes() == b for f, b in want.items())
            rows.append({"trial": t, "kill_after_frames": done, "resume_rc": r.returncode, "identical": bool(same)})
            print(f"trial {t:2d}: killed after {done:3d} frames, resume rc {r.returncode}, "
                  f"{'identical' if same else 'DIFFERENT'}", file=sys.stderr)
            shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    ok = sum(r["identical"] for r in rows)
    name = f"resume-{device_slug(dev)}"
    save_json(f"{name}.json", {"environment": environment(), "device": dev.describe(), "algorithm": args.algorithm,
                               "frames": args.frames, "rows": rows, "identical": ok, "trials": len(rows)})
    md = (f"SIGKILL at a random frame, then `clpfpso track --resume` (`bench/resume.py`, {args.algorithm}, "
          f"{args.frames}-frame synthetic walk, device {dev.name}): poses.csv and states.csv byte-identical to the "
          f"uninterrupted run in {ok} of {len(rows)} trials (kills after "
          f"{', '.join(str(r['kill_after_frames']) for r in rows)} frames).\n")
    (RESULTS / f"{name}.md").write_text(md)
    print(md)
    return 0 if ok == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
