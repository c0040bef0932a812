"""`swarmctl design CONFIG [--json] [--h H] [--route auto|psd|gain]`: design a formation.

Prints which stress route was taken and why, the spectrum, the motion-parameter residuals and,
per mode, the exact critical gain, Theorem 1's bound, the steady motion on S and the largest
control period; `--json` prints the design document agents consume (docs/design-json.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="formation YAML file (e.g. configs/paper8.yaml)")
    parser.add_argument("--json", action="store_true", help="print the design document as JSON")
    parser.add_argument("--h", type=float, default=None, help="use this gain h instead of the "
                        "recommended one")
    parser.add_argument("--route", choices=["auto", "psd", "gain"], default=None,
                        help="force a stress route (default: the file's `route`, else auto)")
    parser.add_argument("--output", "-o", default=None, help="write the JSON here instead of "
                        "stdout (implies --json)")


def run(args: argparse.Namespace) -> int:
    from swarmctl.config.formation import load_formation
    from swarmctl.formation.blas import single_threaded_blas
    from swarmctl.formation.design import design_formation

    single_threaded_blas()
    config = load_formation(args.config)
    design = design_formation(config, h=args.h, route=args.route)
    if args.json or args.output:
        text = json.dumps(_finite(design.to_json()), indent=1)
        if args.output:
            with open(args.output, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
            print(f"wrote {args.output}")
        else:
            sys.stdout.write(text + "\n")
        return 0
    print(report(design))
    return 0


def _finite(obj):
    """JSON has no inf/nan: write them as null."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _c(z: complex) -> str:
    if abs(z.imag) < 1e-12:
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.4g}i"


def report(design) -> str:
    s = design.stress
    cfg = design.config
    out = [
        f"formation {cfg.name} ({cfg.source}): n = {design.n} agents in {design.m}D, "
        f"{len(design.framework.edges)} edges",
        f"stress route: {s.route} - {s.reason}",
        f"  spectrum of K L (non-zero part): margin (min Re) = {s.margin:.4g}, "
        f"max |lambda| = {s.lambda_max:.4g}, ratio = {s.ratio:.4g}",
    ]
    if s.route == "gain":
        out.append("  gains k_i: " + ", ".join(f"{k:.3f}" for k in design.gains))
    out.append(f"  max mu residual over agents and basis motions: {design.mu.residual.max():.2e}")
    out.append(f"recommended h = {design.h:.4g}; largest control period (all modes) = "
               f"{design.control_period_max:.4g} s")
    out.append(f"{'mode':<12} {'h*':>9} {'Thm 1':>9} {'alpha(h)':>9} {'dt_max':>8}  "
               f"on-shape eigenvalues / fixed point")
    for name, st in design.per_mode.items():
        ev = ", ".join(_c(z) for z in st.on_shape_eigenvalues)
        fp = ("fixed point " + "(" + ", ".join(f"{x:.3g}" for x in st.fixed_point) + ")"
              if st.fixed_point is not None else "no fixed point")
        out.append(f"{name:<12} {st.h_critical:9.4g} {st.theorem_bound:9.4g} "
                   f"{st.off_shape_abscissa:9.3g} {st.max_period:8.3g}  [{ev}]; {fp}")
    return "\n".join(out)
