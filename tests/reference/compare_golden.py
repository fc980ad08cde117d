#!/usr/bin/env python3
"""Compare a regenerated golden file with the committed one; print a diff summary.

Usage: compare_golden.py COMMITTED REGENERATED
       compare_golden.py --self-test GOLDEN   (the comparison's own check; check.sh runs it)

Exit 0 when the two files are byte-identical. Otherwise print, per differing field, the number of
differing entries and the largest absolute and relative difference. A file whose structure, strings
and integers are identical and whose floats all agree to GOLDEN_RTOL (relative to each array's
largest entry, or to the value for a scalar; default 1e-13, a few hundred times the double
rounding) is accepted with a warning: XLA's code for another host CPU sums in another order and
differs in the last bits (measured: at most 1.2e-15 of an array's largest entry, on an AMD EPYC
host against the Intel host that wrote the file). Anything else exits 1. GOLDEN_RTOL=0 demands
byte identity.
"""

import json
import os
import sys

# Largest accepted difference, relative to each array's largest entry (see the module doc).
DEFAULT_RTOL = 1e-13


def walk(a, b, path, out):
    if type(a) is not type(b) and not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        out.append((path, "type %s vs %s" % (type(a).__name__, type(b).__name__), None))
        return
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append((path + "." + k, "key only in %s" % ("committed" if k in a else "regenerated"), None))
            else:
                walk(a[k], b[k], path + "." + k, out)
    elif isinstance(a, list):
        if len(a) != len(b):
            out.append((path, "length %d vs %d" % (len(a), len(b)), None))
            return
        if a and all(isinstance(v, float) for v in a + b):
            n = 0
            worst_abs = 0.0
            worst_rel = 0.0
            scale = max(abs(v) for v in a) or 1.0
            for x, y in zip(a, b):
                if x != y:
                    n += 1
                    worst_abs = max(worst_abs, abs(x - y))
                    worst_rel = max(worst_rel, abs(x - y) / max(abs(x), 1e-300))
            if n:
                out.append(
                    (
                        path,
                        "%d of %d floats differ: max abs %.3e (%.3e of the array's max), max rel %.3e"
                        % (n, len(a), worst_abs, worst_abs / scale, worst_rel),
                        worst_abs / scale,
                    )
                )
            return
        for i, (x, y) in enumerate(zip(a, b)):
            walk(x, y, "%s[%d]" % (path, i), out)
    elif isinstance(a, float) or isinstance(b, float):
        if a != b:
            rel = abs(a - b) / max(abs(a), 1e-300)
            out.append((path, "%r vs %r (rel %.3e)" % (a, b, rel), rel))
    elif a != b:
        out.append((path, "%r vs %r" % (a, b), None))


def compare(committed, regenerated, rtol):
    """Exit code of the comparison of two golden files, accepting rounding-level float
    differences up to `rtol` (0: byte identity only); prints the diff summary."""
    with open(committed, "rb") as f:
        ca = f.read()
    with open(regenerated, "rb") as f:
        cb = f.read()
    if ca == cb:
        print("golden.json: regenerated file is byte-identical (%d bytes)" % len(ca))
        return 0
    try:
        a = json.loads(ca)
        b = json.loads(cb)
    except ValueError as e:
        print("golden.json DIFFERS from the regenerated file and one of them is not valid JSON: %s" % e)
        return 1
    # Name the cases in the paths.
    out = []
    walk(a, b, "$", out)
    names = [c.get("name", "?") for c in a.get("cases", [])]
    print("golden.json DIFFERS from the regenerated file (%d vs %d bytes); %d field(s):" % (len(ca), len(cb), len(out)))
    for path, what, _ in out[:60]:
        for i, nm in enumerate(names):
            path = path.replace("$.cases[%d]" % i, "[%s]" % nm)
        print("  %s: %s" % (path, what))
    if len(out) > 60:
        print("  ... and %d more" % (len(out) - 60))
    worst = max((r for _, _, r in out if r is not None), default=0.0)
    if out and all(r is not None and r <= rtol for _, _, r in out):
        print(
            "WARNING: accepted: the floats differ only at rounding level (largest %.3e <= GOLDEN_RTOL %.0e)"
            % (worst, rtol)
        )
        return 0
    print("Regenerate with tests/reference/check.sh --update if the script change is intended.")
    return 1


def self_test(golden):
    """The comparison's own check, on copies of `golden`: identical and rounding-level copies are
    accepted, a 1e-10 change of a loss, a changed string and (with GOLDEN_RTOL=0) a rounding-level
    change are refused. Returns 0 when every case gives its expected exit code."""
    import contextlib
    import copy
    import io
    import tempfile

    with open(golden) as f:
        base = json.load(f)

    def rounding(g):
        # The PSF's largest entry, moved by 1e-15 of itself (a few units in the last place).
        arr = g["cases"][0]["outputs"]["psf"]
        i = max(range(len(arr)), key=lambda k: abs(arr[k]))
        arr[i] += 1e-15 * abs(arr[i])

    def loss(g):
        g["cases"][0]["outputs"]["wls"]["loss"] *= 1.0 + 1e-10

    def string(g):
        g["cases"][0]["name"] += "_changed"

    # (name, change to a copy or None for the file's own bytes, tolerance, expected exit code)
    cases = [
        ("identical", None, DEFAULT_RTOL, 0),
        ("rounding-level array entry", rounding, DEFAULT_RTOL, 0),
        ("loss changed by 1e-10", loss, DEFAULT_RTOL, 1),
        ("string changed", string, DEFAULT_RTOL, 1),
        ("rounding-level entry, GOLDEN_RTOL=0", rounding, 0.0, 1),
    ]
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, change, rtol, want in cases:
            path = os.path.join(tmp, "golden.json")
            with open(path, "w") as f:
                if change is None:
                    with open(golden) as src:
                        f.write(src.read())
                else:
                    g = copy.deepcopy(base)
                    change(g)
                    json.dump(g, f, sort_keys=True, indent=1)
            with contextlib.redirect_stdout(io.StringIO()):
                got = compare(golden, path, rtol)
            if got != want:
                print("compare_golden self-test: %s: exit %d, expected %d" % (name, got, want))
                failed += 1
    print("compare_golden self-test: %d of %d cases as expected" % (len(cases) - failed, len(cases)))
    return 1 if failed else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--self-test":
        sys.exit(self_test(sys.argv[2]))
    sys.exit(compare(sys.argv[1], sys.argv[2], float(os.environ.get("GOLDEN_RTOL", DEFAULT_RTOL))))
