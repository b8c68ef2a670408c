"""A paper-appendix LaTeX of a certificate (pdflatex, standard packages: T1 fonts, lmodern,
amsmath, booktabs, url).

Every number printed in the LaTeX is the certificate's exact rational (\\frac{p}{q}); decimal
values appear only in parentheses, rounded down (masses, radii and gamma are lower bounds).
Long formulas are broken by their estimated width, paths are project-relative and breakable,
and the certificate's strings are read with the checker's parser (no eval) and escaped.
"""

from __future__ import annotations

import re
import tomllib
from fractions import Fraction
from pathlib import Path

import sympy as sp

from certsym.checker.network import decimal_down, mass_text
from certsym.checker.values import Malformed, parse_expr
from certsym.io.certificate import project_path
from certsym.phase2.mass import box_mass_lower

LINE_WIDTH = 64          # characters of a display line (10pt, 2 cm margins, \small formulas)


def tex_rational(q) -> str:
    q = Fraction(q)
    if q.denominator == 1:
        return str(q.numerator)
    sign = "-" if q < 0 else ""
    return f"{sign}\\frac{{{abs(q.numerator)}}}{{{q.denominator}}}"


def tex_exact(q) -> str:
    """An exact rational in inline math: \\frac{p}{q}, or p/q with a possible line break every
    8 digits when it is long (a mass near 0 has a denominator of hundreds of digits)."""
    q = Fraction(q)
    if max(len(str(abs(q.numerator))), len(str(q.denominator))) <= 30:
        return tex_rational(q)
    chunk = lambda n: "\\allowbreak ".join(str(n)[i:i + 8] for i in range(0, len(str(n)), 8))  # noqa: E731
    return ("-" if q < 0 else "") + f"{chunk(abs(q.numerator))}/\\allowbreak {chunk(q.denominator)}"


def tex_width(tex: str) -> int:
    """A rough width in characters: a fraction counts its longer part, commands nothing."""
    tex = re.sub(r"\\frac\{(\d+)\}\{(\d+)\}", lambda m: "0" * max(len(m.group(1)), len(m.group(2))), tex)
    return len(re.sub(r"\\[a-zA-Z]+|[{}^_]", "", tex))


def tex_lines(pieces: list[str], width: int = LINE_WIDTH) -> list[str]:
    """Consecutive pieces joined into lines of at most `width` (each line at least one piece)."""
    lines, line = [], ""
    for p in pieces:
        if line and tex_width(line) + tex_width(p) > width:
            lines.append(line)
            line = ""
        line = f"{line} {p}" if line else p
    return lines + [line] if line else lines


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
    """align* with a line break wherever the next term would pass the line width."""
    pieces = tex_poly_lines(terms, names)
    if pieces[0].startswith("+ "):
        pieces[0] = pieces[0][2:]
    body = f"{name} ={{}}& " + " \\\\\n&".join(tex_lines(pieces))
    return "{\\small\n\\begin{align*}\n" + body + "\n\\end{align*}}\n"


def tex_names(states) -> list[str]:
    return [sp.latex(sp.Symbol(s)) for s in states]


def tex_region_pieces(region: dict, states) -> list[str]:
    """A region (over the named states) as LaTeX pieces that may stand on lines of their own
    (\\big( and \\big) are of fixed size, so they may be on different lines)."""
    kind, data = next(iter(region.items()))
    if kind in ("box", "outside_box"):
        o, c = ("[", "]") if kind == "box" else ("(", ")")
        pieces = [("\\times " if i else "") + f"{o}{tex_rational(a)}, {tex_rational(b)}{c}" for i, (a, b) in enumerate(data)]
        if kind == "outside_box":
            pieces[0] = f"\\mathbb{{R}}^{{{len(states)}}} \\setminus \\big(" + pieces[0]
            pieces[-1] += "\\big)"
        return pieces
    if kind == "ball":
        c = ", ".join(tex_rational(v) for v in data["center"])
        return [f"\\{{x : \\lVert x - ({c}) \\rVert \\le {tex_rational(data['radius'])}\\}}"]
    pieces = [(",\\ " if i else "\\{x : ") + _tex_relation(s, states) for i, s in enumerate(data)]
    pieces[-1] += "\\}"
    return pieces


def _symbols(names) -> dict:
    return {n: sp.Symbol(n) for n in names}


def _tex_expr(text: str, names) -> str:
    """An expression of the certificate in LaTeX, read by the checker's parser (no eval)."""
    try:
        return sp.latex(parse_expr(text, _symbols(names), "expression"))
    except Malformed:
        return f"\\text{{{_escape(text)}}}"


def _tex_relation(text: str, names) -> str:
    for op, tex in ((">=", "\\ge"), ("<=", "\\le"), ("==", "=")):
        if op in text:
            a, b = text.split(op, 1)
            return f"{_tex_expr(a, names)} {tex} {_tex_expr(b, names)}"
    return f"\\text{{{_escape(text)}}}"


def _escape(text: str) -> str:
    """Text-mode LaTeX of a string: special characters escaped, others than printable ASCII
    dropped."""
    out = []
    for ch in str(text):
        if ch in "\\{}$&%#_^~":
            out.append({"\\": "\\textbackslash{}", "^": "\\textasciicircum{}", "~": "\\textasciitilde{}"}.get(ch, "\\" + ch))
        elif " " <= ch <= "~":
            out.append(ch)
    return "".join(out)


def tex_decimal(q, sig: int = 4) -> str:
    """q rounded down to sig significant digits (a lower bound), as LaTeX."""
    return tex_number(decimal_down(Fraction(q), sig))


def tex_number(text: str) -> str:
    """A decimal of mass_text/decimal_down ("1 - 8.7e-6", "7.55e-147") in math mode."""
    return re.sub(r"([0-9.]+)e([+-]?)0*([0-9]+)", lambda m: f"{m.group(1)} \\cdot 10^{{{'-' if m.group(2) == '-' else ''}"
                  f"{m.group(3)}}}", text)


def tex_mass(q) -> str:
    return tex_number(mass_text(Fraction(q)))


def tex_path(path: str) -> str:
    return f"\\path{{{path}}}"


def latex_appendix(cert: dict, cert_path: str = "CERT.json", fragment: bool = False,
                   system_file: Path | None = None) -> str:
    """The appendix of a certificate; cert_path and system_file (found by the caller) are
    printed project-relative (certificate.project_path)."""
    b = cert["barrier"]
    sysd = b["system"]
    names = tex_names(sysd["states"])
    states = list(sysd["states"])
    out = []
    title = _escape(sysd.get("title", sysd["name"]))
    out.append(f"\\section*{{Safety certificate: {title}}}\n")
    out.append("\\subsection*{System}\n\\begin{align*}\n")
    rows = [f"\\dot{{{sp.latex(sp.Symbol(s))}}} &= {_tex_expr(sysd['dynamics'][s], states + [sysd['control']])}"
            for s in states]
    out.append(" \\\\\n".join(rows) + "\n\\end{align*}\n")
    sets = b["sets"]
    out.append("with the exact (outward-enclosed) sets\n\\begin{align*}\n")
    lines = []
    for label, region in (("\\Psi", sets["domain"]), ("\\Theta", sets["initial"])):
        lines.append(f"{label} &= " + " \\\\\n&\\quad ".join(tex_lines(tex_region_pieces(region, states))))
    unsafe = []
    for i, region in enumerate(sets["unsafe"]):
        pieces = tex_region_pieces(region, states)
        pieces[0] = ("\\cup " if i else "") + "\\big(" + pieces[0]
        pieces[-1] += "\\big)"
        unsafe += pieces
    lines.append("X_u &= " + " \\\\\n&\\quad ".join(tex_lines(unsafe)))
    out.append(" \\\\\n".join(lines) + "\n\\end{align*}\n")
    out.append("Source files: system \\texttt{sha256} "
               f"\\texttt{{{_escape(sysd['sha256']['system'][:16])}\\ldots}}, weights "
               f"\\texttt{{{_escape(sysd['sha256']['weights'][:16])}\\ldots}}.\n\n")
    route = b.get("level_set", "sos")
    out.append("\\subsection*{Barrier certificate}\n")
    if route == "sos":
        g = Fraction(b["gamma"])
        out.append("Polynomial controller and safe control set $[p(x) - \\gamma, p(x) + \\gamma]$ with\n")
        out.append(f"\\[ \\gamma = {tex_rational(g)} \\quad (\\ge {tex_decimal(g, 6)}) \\]\n")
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
        out.append(_weights_text(w))
    paper = cert.get("meta", {}).get("paper", {}) or _paper_of_system_file(system_file)
    out.append(_results_table(cert, paper))
    shown_cert = project_path(cert_path)
    check = f"\\texttt{{certsym check}} {tex_path(shown_cert)}"
    if system_file is not None:
        check += f" \\texttt{{-{{}}-system}} {tex_path(project_path(system_file))}"
    out.append("\\subsection*{Re-checking}\n\\begin{flushleft}\n" + check + "\n\\end{flushleft}\n")
    body = "".join(out)
    if fragment:
        return body
    return ("\\documentclass[10pt]{article}\n\\usepackage[margin=2cm]{geometry}\n"
            "\\usepackage[T1]{fontenc}\n\\usepackage{lmodern}\n"
            "\\usepackage{amsmath,amssymb,booktabs,url}\n\\allowdisplaybreaks\n\\emergencystretch=3em\n"
            "\\begin{document}\n" + body + "\\end{document}\n")


def _weights_text(w: dict) -> str:
    box = w["boxes"][0]
    leaves = [n_[1] for b in w["boxes"] for n_ in b["cover"]["nodes"] if n_[0] == "l"]
    counts = {r: leaves.count(r) for r in sorted(set(leaves))}
    out = ["\\subsection*{Safe weight set}\n",
           f"Target: {_escape(w['target'])}. {len(w['bayes_index'])} Bayesian weights; "
           f"{len(w['boxes'])} weight box(es). "]
    if "radius" in box:
        r = Fraction(box["radius"])
        out.append(f"The box $S = \\mu \\pm r\\sigma$ has $r = {tex_rational(r)}$ "
                   f"($\\ge {tex_decimal(r)}$): every weight within $r$ standard deviations of its mean. ")
    elif "inner_radius" in box:
        r = Fraction(box["inner_radius"])
        out.append("The box is shaped per weight (radii from output sensitivities on $B = 0$) "
                   f"and contains $S = \\mu \\pm r\\sigma$ with $r = {tex_rational(r)}$ "
                   f"($\\ge {tex_decimal(r)}$). ")
    if len(w["boxes"]) > 1:
        out.append(f"The other {len(w['boxes']) - 1} boxes are disjoint from it and from "
                   "each other (branch and bound in weight space); $W$ is their union. ")
    m = Fraction(w["mass_lower_bound"])
    out.append(f"Proven lower bound of its Gaussian mass: $P(W) \\ge {tex_exact(m)}$ "
               f"($\\ge {tex_mass(m)}$). ")
    tex_reason = lambda r: f"${r}$" if r in ("B>0", "B<0") else _escape(r)  # noqa: E731
    out.append(f"The state covers have {len(leaves)} leaves in all (" + ", ".join(
        f"{tex_reason(k)}: {v}" for k, v in counts.items()) + ").\n\n")
    return "".join(out)


def _results_table(cert: dict, paper: dict) -> str:
    """Our figures (rounded down), with the published ones when the system file has [paper]."""
    b = cert["barrier"]
    w = cert.get("weights")
    b0 = w["boxes"][0] if w else {}
    ours_r = f"${tex_rational(b0.get('radius', b0.get('inner_radius')))}$" if w else "--"
    ours_w = f"${tex_mass(w['mass_lower_bound'])}$" if w else "--"
    ours_m = ours_w
    if w and len(w["boxes"]) > 1:        # P_S: the first box alone; P_SWB: the union W
        ours_m = f"${tex_mass(_first_box_mass(w))}$"
    else:
        ours_w = "--"
    gamma = f"${tex_decimal(b['gamma'])}$" if b.get("gamma") else "--"
    rows = [("this certificate (proven, rounded down)", gamma, ours_r, ours_m, ours_w)]
    if paper:
        rows.append(("Zeng et al. (published)", str(paper.get("gamma", "--")), str(paper.get("r_S", "--")),
                     str(paper.get("P_S", "--")), str(paper.get("P_SWB", "--"))))
        if "lechner_r" in paper:
            rows.append(("Lechner et al.", "--", str(paper["lechner_r"]), str(paper["lechner_P"]), "--"))
    text = ("\\begin{center}\n\\begin{tabular}{lrrrr}\n\\toprule\n"
            " & $\\gamma$ & $r_S$ & $P_S$ & $P_{SWB}$ \\\\\n\\midrule\n")
    text += "".join(" & ".join(_escape(c) if not c.startswith("$") else c for c in r) + " \\\\\n" for r in rows)
    text += "\\bottomrule\n\\end{tabular}\n\\end{center}\n"
    text += ("Ours are proven lower bounds: $P_S$ of the first box (it contains $\\mu \\pm r_S\\sigma$), "
             "$P_{SWB}$ of the union $W$ of all boxes.")
    if paper:
        text += " The published $P_{SWB}$ is a per-coordinate product of unions, not a sound bound."
    return text + "\n\n"


def _paper_of_system_file(system_file: Path | None) -> dict:
    """The [paper] table of the certificate's system file, if it has one."""
    if system_file is None:
        return {}
    try:
        paper = tomllib.loads(Path(system_file).read_text()).get("paper", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}
    return paper if isinstance(paper, dict) else {}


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
