"""Compares a golden folder made by scripts/golden.sh with the committed one.

    python scripts/python/golden_compare.py tests/golden NEW_DIR [SETTING...] [--variants V,...]

With --variants, only those variants' files are compared (a run of part of a setting).

R (every CSV) and the checkpoints' tensor digests (policy weights, replay buffer) must be
identical; the final memoVB state must agree to 1e-12 relative in every number (the
differential collection sums in fixed point where main summed f64) and exactly in its shape.
Prints one line per check and exits 1 on any difference.
"""
import gzip
import json
import math
import pathlib
import sys

REL = 1e-12


def close(a, b, path, out):
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            out.append(f"{path}: keys {sorted(a)} vs {sorted(b)}")
            return
        for k in a:
            close(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} vs {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            close(x, y, f"{path}[{i}]", out)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if not (a == b or math.isclose(a, b, rel_tol=REL, abs_tol=1e-300)):
            out.append(f"{path}: {a!r} vs {b!r}")
    elif a != b:
        out.append(f"{path}: {a!r} vs {b!r}")


def main():
    args = sys.argv[1:]
    variants = None
    if "--variants" in args:
        i = args.index("--variants")
        variants = args[i + 1].split(",")
        del args[i : i + 2]
    gold, new = pathlib.Path(args[0]), pathlib.Path(args[1])
    settings = args[2:] or sorted(p.name for p in gold.iterdir() if p.is_dir())

    def wanted(rel):
        # R_<variant>_seed<s>.csv, or a file under <variant>_seed<s>/
        if variants is None:
            return True
        head = rel.parts[1] if len(rel.parts) > 1 else rel.parts[0]
        return any(head.startswith(f"{v}_seed") or head.startswith(f"R_{v}_seed") for v in variants)
    bad = 0
    for setting in settings:
        for csv in sorted((gold / setting).glob("R_*.csv")):
            if not wanted(csv.relative_to(gold)):
                continue
            other = new / setting / csv.name
            ok = other.is_file() and other.read_text() == csv.read_text()
            print(f"{'ok  ' if ok else 'DIFF'} {setting}/{csv.name}")
            bad += not ok
        for digest in sorted((gold / setting).glob("*/task_*/tensors.sha256")):
            rel = digest.relative_to(gold)
            if not wanted(rel):
                continue
            other = new / rel
            ok = other.is_file() and other.read_text() == digest.read_text()
            print(f"{'ok  ' if ok else 'DIFF'} {rel}")
            bad += not ok
        for state in sorted((gold / setting).glob("*/knowledge.final.json.gz")):
            rel = state.relative_to(gold)
            if not wanted(rel):
                continue
            other = new / rel
            diffs = []
            if not other.is_file():
                diffs.append("missing")
            else:
                a = json.loads(gzip.decompress(state.read_bytes()))
                b = json.loads(gzip.decompress(other.read_bytes()))
                close(a, b, "state", diffs)
            print(f"{'ok  ' if not diffs else 'DIFF'} {rel} (1e-12 relative)")
            for d in diffs[:5]:
                print(f"       {d}")
            bad += bool(diffs)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
