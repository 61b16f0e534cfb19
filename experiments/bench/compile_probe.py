"""Which fusions make XLA's compile of a training chunk slow: the largest fused computations of
the optimised module, with the JAX scopes of their ops.

Why (session 22): on an H100, free_ant `rerl` and `rerl_ppo` took 514-526 s to compile (88 s on
an H200 in session 21, same code); XLA's alarm named one module, `input_reduce_fusion`, at
7 min 23 s. The fusion is XLA's choice for the card, so it is found on the card:

    python3 experiments/bench/compile_probe.py --env free_ant --method rerl --timeout 200

runs learning_speed.py's compile (3 seeds, the env's config) in a child with XLA's HLO dump on,
stops it after --timeout s (the module is dumped right after fusion, and optimised, before
code generation), and prints the --top largest fusions of the largest optimised
module: name, kind, instruction count, and the JAX scopes (op_name tails) most of its ops come
from. --dump-only DIR reads an existing dump instead. Bad input: one line on stderr, exit 2.
"""

import argparse
import collections
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FUSION = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*? fusion\(.*?kind=(k\w+).*?calls=%?([\w.\-]+)")
COMPUTATION = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) (?:\(.*\) -> .*)?\{\s*$")
OP_NAME = re.compile(r'op_name="([^"]+)"')


class InputError(ValueError):
    pass


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="free_ant")
    parser.add_argument("--method", default="rerl")
    parser.add_argument("--variant", default="ref", help="a learning_speed.py variant")
    parser.add_argument("--timeout", type=float, default=200.0,
                        help="seconds the child compiles before it is stopped")
    parser.add_argument("--top", type=int, default=8, help="fusions to list")
    parser.add_argument("--dump", default=None, help="dump folder (default: a temporary one)")
    parser.add_argument("--dump-only", default=None, metavar="DIR",
                        help="read this dump; compile nothing")
    args = parser.parse_args(argv)
    if not args.timeout > 0:
        raise InputError(f"--timeout must be > 0, got {args.timeout}")
    if args.top < 1:
        raise InputError(f"--top must be >= 1, got {args.top}")
    if args.dump_only is not None and not Path(args.dump_only).is_dir():
        raise InputError(f"--dump-only {args.dump_only}: not a folder")
    return args


def compile_with_dump(args, dump: Path) -> int:
    """The child: learning_speed.py's compile of one variant with the dump on; its exit code
    (124 when stopped at --timeout)."""
    flags = os.environ.get("XLA_FLAGS", "")
    # Also the module right after GPU fusion: autotuning runs later in the HLO passes, so a compile
    # stopped there has no optimised module yet.
    env = {**os.environ, "XLA_FLAGS": f"{flags} --xla_dump_to={dump} --xla_dump_hlo_as_text "
                                      "--xla_dump_hlo_pass_re=priority-fusion"}
    cmd = [sys.executable, str(ROOT / "experiments" / "bench" / "learning_speed.py"),
           "--env", args.env, "--method", args.method, "--variants", args.variant,
           "--minutes", "0.01", "--out", str(dump / "run")]
    with open(dump / "child.log", "w") as log:  # why a child failed (session 22: exit 1)
        try:
            return subprocess.run(cmd, env=env, timeout=args.timeout, stdout=log,
                                  stderr=subprocess.STDOUT).returncode
        except subprocess.TimeoutExpired:
            return 124


def where(op_name: str) -> str:
    """The telling tail of a JAX op_name: the last function scopes before the primitive, e.g.
    'proposers.rerl.score/vmap/reduce_min' (XLA's text dump names stack frames by id only)."""
    parts = [p for p in op_name.split("/") if p not in ("while", "body", "closed_call", "vmap()")
             and not p.startswith(("jit(train_chunk)", "cond", "branch_"))]
    return "/".join(parts[-5:])


def fusions(text: str) -> list[dict]:
    """Every fusion instruction of an HLO text module: name, kind, the called computation's
    instruction count and its ops' source lines (most common first)."""
    bodies, current = {}, None
    for line in text.splitlines():
        if current is None:
            match = COMPUTATION.match(line)
            if match:
                current, bodies[match.group(1)] = match.group(1), []
        elif line.strip() == "}":
            current = None
        else:
            bodies[current].append(line)
    found = []
    for lines in bodies.values():
        for line in lines:
            match = FUSION.match(line)
            if match:
                name, kind, called = match.groups()
                body = bodies.get(called, [])
                sources = collections.Counter(
                    where(m.group(1)) for m in map(OP_NAME.search, body) if m)
                found.append({"name": name, "kind": kind, "computation": called,
                              "instructions": len(body),
                              "sources": sources.most_common(4)})
    return sorted(found, key=lambda f: -f["instructions"])


def report(dump: Path, top: int) -> str:
    modules = sorted((p for p in dump.glob("*.txt") if "after_optimizations.txt" in p.name
                      or "priority-fusion" in p.name), key=lambda p: -p.stat().st_size)
    if not modules:
        return f"no fused module in {dump} (the compile stopped before fusion?)"
    lines = [f"{len(modules)} fused modules; the largest: {modules[0].name} "
             f"({modules[0].stat().st_size / 1e6:.1f} MB); train_chunk's: "
             + ", ".join(p.name for p in modules if "train_chunk" in p.name)[:600]]
    named = sorted(p.name for p in dump.glob("*input_reduce_fusion*"))
    if named:
        lines.append("modules named after a fusion: " + ", ".join(named[:6]))
    found = fusions(modules[0].read_text())
    reductions = [f for f in found if "reduce" in f["name"]]
    lines.append(f"{len(found)} fusions, {len(reductions)} named after a reduce; the largest of "
                 "all, then of those:")
    for f in found[:top] + reductions[:top]:
        lines.append(f"{f['instructions']:6d} instructions  {f['kind']:8s} {f['name']}")
        lines.extend(f"        {n:5d} × {s}" for s, n in f["sources"])
    return "\n".join(lines)


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.dump_only is not None:
        print(report(Path(args.dump_only), args.top))
        return 0
    dump = Path(args.dump or tempfile.mkdtemp(prefix="compile-probe-"))
    dump.mkdir(parents=True, exist_ok=True)
    code = compile_with_dump(args, dump)
    print(f"{args.env}/{args.method} {args.variant}: child exit {code} "
          f"({'stopped at --timeout' if code == 124 else 'finished'}); dump {dump}")
    if code not in (0, 124):
        tail = (dump / "child.log").read_text().splitlines()[-6:]
        print("the child's last lines:\n  " + "\n  ".join(tail))
    print(report(dump, args.top))
    return 2 if code == 2 else 0  # the child's bad input (its one line is above)


if __name__ == "__main__":
    sys.exit(main())
