"""A paper-appendix LaTeX of a certificate (pdflatex, standard packages).

Every number printed in the LaTeX is the certificate's exact rational (\\frac{p}{q}); decimal
values appear only in parentheses, marked with \\approx.
"""

from __future__ import annotations

import tomllib
from fractions import Fraction
from pathlib import Path

import sympy as sp

from certsym.phase2.mass import box_mass_lower

TERMS_PER_LINE = 3


def tex_rational(q) -> str:
    q = Fraction(q)
    if q.denominator == 1:
        return str(q.numerator)
    sign = "-" if q < 0 else ""
    return f"{sign}\\frac{{{abs(q.numerator)}}}{{{q.denominator}}}"


def tex_monomial(e, names) -> str:
    parts = []
    for name, k in zip(names, e):
        if k == 1:
            parts.append(name)
        elif k > 1:
            parts.append(f"{name}^{{{k}}}")
    return " ".join(parts)


def tex_poly_lines(terms, names) -> list[str]:
    """Terms of a POLY as signed LaTeX pieces (exact coefficients)."""
    out = []
    for e, c in terms:
        q = Fraction(c)
        if q == 0:
            continue
        mono = tex_monomial(e, names)
        mag = abs(q)
        coef = "" if (mag == 1 and mono) else tex_rational(mag)
        sign = "-" if q < 0 else "+"
        out.append(f"{sign} {coef}\\,{mono}" if coef and mono else f"{sign} {coef or mono}")
    return out or ["0"]


def tex_poly_block(name: str, terms, names) -> str:
    """align* with line breaks every TERMS_PER_LINE terms."""
    pieces = tex_poly_lines(terms, names)
    if pieces[0].startswith("+ "):
        pieces[0] = pieces[0][2:]
    lines = [" ".join(pieces[i:i + TERMS_PER_LINE]) for i in range(0, len(pieces), TERMS_PER_LINE)]
    body = f"{name} ={{}}& " + " \\\\\n&".join(lines)
    return "{\\small\n\\begin{align*}\n" + body + "\n\\end{align*}}\n"


def tex_names(states) -> list[str]:
    return [sp.latex(sp.Symbol(s)) for s in states]


def tex_region(region: dict, names) -> str:
    kind, data = next(iter(region.items()))
    if kind == "box":
        return " \\times ".join(f"[{tex_rational(a)}, {tex_rational(b)}]" for a, b in data)
    if kind == "outside_box":
        inner = " \\times ".join(f"({tex_rational(a)}, {tex_rational(b)})" for a, b in data)
        return f"\\mathbb{{R}}^{{{len(names)}}} \\setminus \\big({inner}\\big)"
    if kind == "ball":
        c = ", ".join(tex_rational(v) for v in data["center"])
        return f"\\{{x : \\lVert x - ({c}) \\rVert \\le {tex_rational(data['radius'])}\\}}"
    return "\\{x : " + ",\\ ".join(_tex_relation(s) for s in data) + "\\}"


def _tex_relation(text: str) -> str:
    for op, tex in ((">=", "\\ge"), ("<=", "\\le"), ("==", "=")):
        if op in text:
            a, b = text.split(op)
            return f"{sp.latex(sp.sympify(a, rational=True))} {tex} {sp.latex(sp.sympify(b, rational=True))}"
    return text


def _escape(text: str) -> str:
    return (text.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("&", "\\&")
            .replace("%", "\\%").replace("#", "\\#"))


def latex_appendix(cert: dict, cert_path: str = "CERT.json", fragment: bool = False) -> str:
    b = cert["barrier"]
    sysd = b["system"]
    names = tex_names(sysd["states"])
    xs = [sp.Symbol(s) for s in sysd["states"]]
    u = sp.Symbol(sysd["control"])
    loc = {s: x for s, x in zip(sysd["states"], xs)}
    loc[sysd["control"]] = u
    out = []
    title = _escape(sysd.get("title", sysd["name"]))
    out.append(f"\\section*{{Safety certificate: {title}}}\n")
    out.append("\\subsection*{System}\n\\begin{align*}\n")
    rows = []
    for s, x in zip(sysd["states"], xs):
        expr = sp.sympify(sysd["dynamics"][s], locals=loc, rational=True)
        rows.append(f"\\dot{{{sp.latex(x)}}} &= {sp.latex(expr)}")
    out.append(" \\\\\n".join(rows) + "\n\\end{align*}\n")
    sets = b["sets"]
    out.append("with the exact (outward-enclosed) sets\n\\begin{align*}\n")
    out.append(f"\\Psi &= {tex_region(sets['domain'], names)} \\\\\n")
    out.append(f"\\Theta &= {tex_region(sets['initial'], names)} \\\\\n")
    unsafe = " \\cup ".join(f"\\big({tex_region(r, names)}\\big)" for r in sets["unsafe"])
    out.append(f"X_u &= {unsafe}\n\\end{{align*}}\n")
    out.append("Source files: system \\texttt{sha256} "
               f"\\texttt{{{sysd['sha256']['system'][:16]}\\ldots}}, weights "
               f"\\texttt{{{sysd['sha256']['weights'][:16]}\\ldots}}.\n\n")
    route = b.get("level_set", "sos")
    out.append("\\subsection*{Barrier certificate}\n")
    if route == "sos":
        g = Fraction(b["gamma"])
        out.append("Polynomial controller and safe control set $[p(x) - \\gamma, p(x) + \\gamma]$ with\n")
        out.append(f"\\[ \\gamma = {tex_rational(g)} \\quad (\\approx {float(g):.6g}) \\]\n")
        out.append(tex_poly_block("p(x)", b["p"], names))
    else:
        out.append("Network route: $B$ was chosen for the network itself; the level-set condition "
                   "is proved by the state-wise cover of the weight set (no tube).\n\n")
    out.append(tex_poly_block("B(x)", b["B"], names))
    models = [m for m in b["dynamics_models"] if m["f0_remainder"] != ["0", "0"]
              or m["f1_remainder"] != ["0", "0"]]
    if models:
        out.append("\\paragraph{Taylor models.} On the box of each model, "
                   "$f_i(x, u) \\in F_{0,i}(x) + R_{0,i} + (F_{1,i}(x) + R_{1,i})\\,u$ with\n")
        out.append("\\begin{align*}\n" + " \\\\\n".join(
            f"R_{{0,{sp.latex(sp.Symbol(m['state']))}}} &= [{tex_rational(m['f0_remainder'][0])}, "
            f"{tex_rational(m['f0_remainder'][1])}], & R_{{1,{sp.latex(sp.Symbol(m['state']))}}} &= "
            f"[{tex_rational(m['f1_remainder'][0])}, {tex_rational(m['f1_remainder'][1])}]"
            for m in models) + "\n\\end{align*}\n")
    out.append("\\paragraph{SOS identities.} Each claim is an exact identity "
               "$\\text{target} - \\varepsilon = s_0 + \\sum_j \\sigma_j g_j + \\sum_k \\mu_k h_k$ "
               "with Gram matrices proved positive semidefinite over $\\mathbb{Q}$.\n\n")
    out.append("\\begin{center}\n\\begin{tabular}{llrrr}\n\\toprule\n"
               "claim & vertex & $\\varepsilon$ & Gram size & multipliers \\\\\n\\midrule\n")
    for c in b["claims"]:
        if c["kind"] == "lie":
            vertex = f"$e = {tex_rational(c['e'])}$"
        elif c["kind"] == "unsafe":
            vertex = f"piece {c['piece']}"
        else:
            vertex = "--"
        out.append(f"{c['kind']} & {vertex} & ${tex_rational(c['margin'])}$ & "
                   f"{len(c['sos']['basis'])} & {len(c['multipliers']) + len(c['eq_multipliers'])} \\\\\n")
    out.append("\\bottomrule\n\\end{tabular}\n\\end{center}\n")
    w = cert.get("weights")
    if w:
        box = w["boxes"][0]
        leaves = [n_[1] for b in w["boxes"] for n_ in b["cover"]["nodes"] if n_[0] == "l"]
        counts = {r: leaves.count(r) for r in sorted(set(leaves))}
        out.append("\\subsection*{Safe weight set}\n")
        out.append(f"Target: {w['target']}. {len(w['bayes_index'])} Bayesian weights; "
                   f"{len(w['boxes'])} weight box(es). ")
        if "radius" in box:
            r = Fraction(box["radius"])
            out.append(f"The box $S = \\mu \\pm r\\sigma$ has $r = {tex_rational(r)}$ "
                       f"($\\approx {float(r):.4g}$). ")
        elif "inner_radius" in box:
            r = Fraction(box["inner_radius"])
            out.append("The box is shaped per weight (radii from output sensitivities on $B = 0$) "
                       f"and contains $S = \\mu \\pm r\\sigma$ with $r = {tex_rational(r)}$ "
                       f"($\\approx {float(r):.4g}$). ")
        if len(w["boxes"]) > 1:
            out.append(f"The other {len(w['boxes']) - 1} boxes are disjoint from it and from "
                       "each other (branch and bound in weight space); $W$ is their union. ")
        m = Fraction(w["mass_lower_bound"])
        out.append(f"Proven lower bound of its Gaussian mass: $P(W) \\ge {tex_rational(m)}$ "
                   f"($\\approx {float(m):.6g}$). ")
        out.append(f"The state covers have {len(leaves)} leaves in all (" + ", ".join(
            f"{_escape(k)}: {v}" for k, v in counts.items()) + ").\n\n")
    out.append(_results_table(cert))
    system_file = _relative(cert.get("meta", {}).get("system_file")
                            or f"examples/benchmarks/{sysd['name']}.toml")
    out.append("\\subsection*{Re-checking}\n\\begin{verbatim}\n"
               f"certsym check {cert_path} --system {system_file}\n"
               "\\end{verbatim}\n")
    body = "".join(out)
    if fragment:
        return body
    return ("\\documentclass[10pt]{article}\n\\usepackage[margin=2cm]{geometry}\n"
            "\\usepackage{amsmath,amssymb,booktabs}\n\\allowdisplaybreaks\n"
            "\\begin{document}\n" + body + "\\end{document}\n")


def _relative(path: str) -> str:
    """A path inside the project as the project-relative path a reader can use."""
    root = Path(__file__).resolve().parents[1]
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return path


def _results_table(cert: dict) -> str:
    b = cert["barrier"]
    paper = cert.get("meta", {}).get("paper", {}) or _paper_of_system_file(cert)
    w = cert.get("weights")
    b0 = w["boxes"][0] if w else {}
    ours_r = tex_rational(b0.get("radius", b0.get("inner_radius"))) if w else "--"
    ours_w = f"{float(Fraction(w['mass_lower_bound'])):.4g}" if w else "--"
    ours_m = ours_w
    if w and len(w["boxes"]) > 1:        # P_S: the first box alone; P_SWB: the union W
        ours_m = f"{float(_first_box_mass(w)):.4g}"
    else:
        ours_w = "--"
    gamma = f"{float(Fraction(b['gamma'])):.4g}" if b.get("gamma") else "--"
    rows = [("this certificate", gamma, f"${ours_r}$", ours_m, ours_w),
            ("Zeng et al. (published)", str(paper.get("gamma", "--")), str(paper.get("r_S", "--")),
             str(paper.get("P_S", "--")), str(paper.get("P_SWB", "--")))]
    if "lechner_r" in paper:
        rows.append(("Lechner et al.", "--", str(paper["lechner_r"]), str(paper["lechner_P"]), "--"))
    text = ("\\begin{center}\n\\begin{tabular}{lrrrr}\n\\toprule\n"
            " & $\\gamma$ & $r_S$ & $P_S$ & $P_{SWB}$ \\\\\n\\midrule\n")
    text += "".join(" & ".join(r) + " \\\\\n" for r in rows)
    text += ("\\bottomrule\n\\end{tabular}\n\\end{center}\n"
             "The published $P_{SWB}$ is a per-coordinate product of unions, not a sound bound; "
             "ours are proven lower bounds: $P_S$ of the first box (it contains "
             "$\\mu \\pm r_S\\sigma$), $P_{SWB}$ of the union $W$ of all boxes.\n\n")
    return text


def _paper_of_system_file(cert) -> dict:
    """The [paper] table of the system file the certificate names (project-relative)."""
    name = cert.get("meta", {}).get("system_file")
    if not name:
        return {}
    path = Path(name)
    if not path.is_absolute() and not path.exists():
        path = Path(__file__).resolve().parents[2] / name
    try:
        return tomllib.loads(path.read_text()).get("paper", {})
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def _first_box_mass(w) -> Fraction:
    """Proven lower bound (arb) of the Gaussian mass of the first weight box."""
    mean, std = w["network"]["mean"], w["network"]["std"]

    def entry(arrs, p_, i):
        flat = arrs[p_]
        while isinstance(flat[0], list):
            flat = [v for row in flat for v in row]
        return Fraction(flat[i])
    mu = [entry(mean, p_, i) for p_, i in w["bayes_index"]]
    sd = [entry(std, p_, i) for p_, i in w["bayes_index"]]
    box = w["boxes"][0]
    return box_mass_lower([Fraction(v) for v in box["lo"]], [Fraction(v) for v in box["hi"]], mu, sd)
