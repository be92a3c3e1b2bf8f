"""Engine revisions side by side in one session: the same benchmark run for each, alternating, so
that their ratios come from one machine at one time (the standard for quoting a speed-up).

Two steps, because the GPU machine gets a copy of the working tree without the git history:

1. ``export`` (here): ``git archive`` each revision's ``warpdem/`` package into ``.ab/<name>/``
   (ignored by git; carry it to the GPU machine) and record names and commits in
   ``.ab/revisions.json``;
2. ``run`` (anywhere): for each round, for each variant, run ``benchmarks/<script>`` of the
   working tree in a subprocess whose ``PYTHONPATH`` puts that revision's engine first, and
   collect every JSON document into one, with the ratio of each variant's speed to the first
   variant's in the same round.

A variant is ``NAME=REVISION`` or ``NAME=REVISION:EXTRA ARGS`` (extra benchmark arguments for
that variant only); the revision ``worktree`` is the working tree itself::

    python benchmarks/ab_revisions.py export 413114b HEAD~1
    python benchmarks/ab_revisions.py run --rounds 2 --out ab_1m.json \\
        --variant old=413114b --variant new=worktree --variant full=worktree:--full-rebuilds \\
        -- profile_step.py --device cuda:0 --particles 1000000 --steps 200

The benchmark scripts read warpdem's counters with ``getattr`` where older engines lack them.
Where a revision's public API differs from the working tree's (so that today's script cannot
drive the old engine), ``run --own-scripts`` runs each revision's own ``benchmarks/<script>``
(``export`` always unpacks ``benchmarks/`` beside ``warpdem/``).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AB_DIR = ROOT / ".ab"
INDEX = "revisions.json"
SPEED_KEY = "particle_steps_per_s"  # the speed a benchmark document reports


def read_index(ab_dir: Path) -> dict:
    """Exported revision names -> commits (empty before the first export)."""
    path = ab_dir / INDEX
    return json.loads(path.read_text()) if path.is_file() else {}


def export(revisions: list[str], ab_dir: Path = AB_DIR) -> dict:
    """Unpack each revision's ``warpdem/`` and ``benchmarks/`` into ``ab_dir/<revision>/`` and
    record its commit."""
    ab_dir.mkdir(parents=True, exist_ok=True)
    index = read_index(ab_dir)
    for rev in revisions:
        commit = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=ROOT, check=True,
                                capture_output=True, text=True).stdout.strip()
        archive = subprocess.run(["git", "archive", "--format=tar", commit, "warpdem", "benchmarks"], cwd=ROOT,
                                 check=True,
                                 capture_output=True).stdout
        target = ab_dir / rev
        target.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=BytesIO(archive)) as tar:
            try:
                tar.extractall(target, filter="data")
            except TypeError:  # Python before 3.11.4: no extraction filters (a git archive is safe)
                tar.extractall(target)
        index[rev] = commit
    (ab_dir / INDEX).write_text(json.dumps(index, indent=1) + "\n")
    return index


def parse_variant(spec: str) -> tuple[str, str, list[str]]:
    """``NAME=REVISION[:EXTRA ARGS]`` -> (name, revision, extra args)."""
    name, sep, rest = spec.partition("=")
    if not sep or not name or not rest:
        raise SystemExit(f"--variant {spec!r}: expected NAME=REVISION or NAME=REVISION:EXTRA ARGS")
    revision, _, extra = rest.partition(":")
    return name, revision, shlex.split(extra)


def engine_path(revision: str, ab_dir: Path = AB_DIR) -> tuple[Path, str]:
    """Where a revision's engine is and which commit it is (``worktree``: the working tree)."""
    if revision == "worktree":
        return ROOT, "worktree"
    index = read_index(ab_dir)
    if revision not in index or not (ab_dir / revision / "warpdem").is_dir():
        raise SystemExit(f"revision {revision!r} is not exported: run `ab_revisions.py export {revision}` first")
    return ab_dir / revision, index[revision]


def speed(doc: dict) -> float | None:
    value = doc.get(SPEED_KEY)
    return float(value) if isinstance(value, (int, float)) else None


def run(variants: list[str], script_args: list[str], rounds: int, ab_dir: Path = AB_DIR,
        timeout_s: float | None = None, own_scripts: bool = False) -> dict:
    """Run the benchmark once per variant and round (alternating); one combined document. With
    ``own_scripts`` each variant runs its own revision's copy of the script."""
    if not script_args:
        raise SystemExit("no benchmark given: add `-- SCRIPT.py ARGS...` after the options")
    script, args = ROOT / "benchmarks" / script_args[0], script_args[1:]
    if not script.is_file():
        raise SystemExit(f"benchmark {script_args[0]!r} not found in {script.parent}")
    parsed = [parse_variant(v) for v in variants]
    if len({name for name, _, _ in parsed}) != len(parsed):
        raise SystemExit("variant names must differ")
    engines = {name: engine_path(rev, ab_dir) for name, rev, _ in parsed}
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for name, rev, extra in parsed:
                path, commit = engines[name]
                own = path / "benchmarks" / script_args[0] if own_scripts else script
                if not own.is_file():
                    raise SystemExit(f"benchmark {script_args[0]!r} not found in {own.parent}")
                out = Path(tmp) / f"{name}_{r}.json"
                env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")]))
                cmd = [sys.executable, str(own), *args, *extra, "--out", str(out)]
                print(f"round {r + 1}/{rounds}, {name} ({rev}): {shlex.join(cmd[1:])}", file=sys.stderr, flush=True)
                done = subprocess.run(cmd, env=env, cwd=ROOT, timeout=timeout_s)
                entry = {"variant": name, "revision": rev, "commit": commit, "extra_args": extra, "round": r,
                         "returncode": done.returncode}
                if done.returncode == 0 and out.is_file():
                    entry["result"] = json.loads(out.read_text())
                runs.append(entry)
    first = parsed[0][0]
    for entry in runs:
        base = next((e for e in runs if e["variant"] == first and e["round"] == entry["round"]), None)
        s, s0 = speed(entry.get("result", {})), speed((base or {}).get("result", {}))
        entry["speed"] = s
        entry["ratio_to_first"] = s / s0 if s and s0 else None
    return {"benchmark": "ab_revisions", "script": script_args[0], "script_args": args, "rounds": rounds,
            "own_scripts": own_scripts,
            "variants": [{"name": n, "revision": r, "commit": engines[n][1], "extra_args": e} for n, r, e in parsed],
            "runs": runs}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    script_args: list[str] = []
    if "--" in argv:
        split = argv.index("--")
        argv, script_args = argv[:split], argv[split + 1:]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="unpack revisions' engines into .ab/")
    ex.add_argument("revisions", nargs="+")
    ex.add_argument("--dir", type=Path, default=AB_DIR)
    ru = sub.add_parser("run", help="run a benchmark for each variant, alternating (benchmark after --)")
    ru.add_argument("--variant", action="append", required=True, help="NAME=REVISION[:EXTRA ARGS]")
    ru.add_argument("--rounds", type=int, default=1)
    ru.add_argument("--dir", type=Path, default=AB_DIR)
    ru.add_argument("--timeout", type=float, default=None, help="seconds per benchmark run")
    ru.add_argument("--own-scripts", action="store_true",
                    help="each variant runs its own revision's benchmarks/SCRIPT (for API changes)")
    ru.add_argument("--out")
    a = ap.parse_args(argv)
    if a.command == "export":
        print(json.dumps(export(a.revisions, a.dir), indent=1))
        return 0
    if a.rounds < 1:
        raise SystemExit(f"--rounds = {a.rounds}: must be at least 1")
    doc = run(a.variant, script_args, a.rounds, a.dir, a.timeout, a.own_scripts)
    for e in doc["runs"]:
        ratio = f"{e['ratio_to_first']:.3f}" if e["ratio_to_first"] else "--"
        sp = f"{e['speed']:.3g}" if e["speed"] else f"failed (rc {e['returncode']})"
        print(f"round {e['round'] + 1} {e['variant']:>12}: {sp} particle-steps/s, "
              f"x{ratio} of {doc['variants'][0]['name']}", file=sys.stderr)
    text = json.dumps(doc, indent=1)
    if a.out:
        Path(a.out).write_text(text + "\n")
    else:
        print(text)
    return 0 if all(e["returncode"] == 0 for e in doc["runs"]) else 1


if __name__ == "__main__":
    sys.exit(main())
