"""`swarmctl design CONFIG [--json] [--h H] [--route auto|psd|gain] [--rate HZ]`: design a
formation.

Prints which stress route was taken and why, the spectrum, the motion-parameter residuals and,
per mode, the exact critical gain, Theorem 1's bound, the steady motion on S and the largest
control period; `--json` prints the design document agents consume (docs/design-json.md).
A design whose largest stable control period is shorter than the control period of `--rate`
gets a warning on stderr (with the numbers and the fix): `swarmctl run` would refuse it.
"""

from __future__ import annotations

import argparse
import json
import sys

DEFAULT_RATE_HZ = 50.0  # the default control.rate_hz of a swarm config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="formation YAML file (e.g. configs/paper8.yaml)")
    parser.add_argument("--json", action="store_true", help="print the design document as JSON")
    parser.add_argument("--h", type=float, default=None, help="use this gain h instead of the "
                        "recommended one")
    parser.add_argument("--route", choices=["auto", "psd", "gain"], default=None,
                        help="force a stress route (default: the file's `route`, else auto)")
    parser.add_argument("--output", "-o", default=None, help="write the JSON here instead of "
                        "stdout (implies --json)")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                        help="the control rate to check the design against (a swarm config's "
                        f"control.rate_hz; default {DEFAULT_RATE_HZ:g})")


def run(args: argparse.Namespace) -> int:
    from swarmctl.config.formation import load_formation
    from swarmctl.formation.blas import single_threaded_blas
    from swarmctl.formation.design import design_formation

    if not args.rate > 0:
        from swarmctl.errors import SwarmctlError

        raise SwarmctlError(f"--rate {args.rate:g} must be > 0 Hz (e.g. 50)")
    single_threaded_blas()
    config = load_formation(args.config)
    design = design_formation(config, h=args.h, route=args.route)
    warning = period_warning(design, args.rate)
    if warning:
        print(f"swarmctl design: warning: {warning}", file=sys.stderr)
    if args.json or args.output:
        text = json.dumps(design.to_json(), indent=1)
        if args.output:
            with open(args.output, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
            print(f"wrote {args.output}")
        else:
            sys.stdout.write(text + "\n")
        return 0
    print(report(design))
    return 0


def period_warning(design, rate_hz: float) -> str | None:
    """What is wrong, with the numbers and the fix, when the agents could not keep the shape at
    this control rate with the design's h (the zero field `form` and every mode of the file)."""
    from swarmctl.formation.document import FORM
    from swarmctl.modes import ModeBook

    doc = design.document
    fields = {FORM: doc.mode_field(FORM), **{name: m.field for name, m in doc.modes.items()}}
    problem = ModeBook(doc, h=design.h).period_problem(
        fields, 1.0 / rate_hz, h_setting="the formation's gain.h (or --h)",
        rate_setting="control.rate_hz")
    if problem is None:
        return None
    return f"{design.config.source}: at a control rate of {rate_hz:g} Hz, {problem}"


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
