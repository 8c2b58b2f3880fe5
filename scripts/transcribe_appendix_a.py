"""Transcribe Appendix A of the seed document into Python expressions.

Run: python scripts/transcribe_appendix_a.py ../shared/seed/000_25d8bce8f91d90d7.txt
It prints one line per printed scalar: label, then the expression with LaTeX turned
into Python (``\\cdot`` -> ``*``, ``c_1`` -> ``c1``), nothing else changed. The
output is what ta40_pin/appendix_a.py holds in PRINTED; tests/test_appendix_a.py
re-runs this on the seed, when the seed is present, and compares.
"""

from __future__ import annotations

import re
import sys


def _clean(tex: str) -> str:
    for token in ("$$", r"\begin{aligned}", r"\end{aligned}", "&", r"\quad"):
        tex = tex.replace(token, " ")
    tex = tex.replace(r"\\", " ").replace(r"\cdot", "*")
    tex = re.sub(r"\b([csad])_(\d)", r"\1\2", tex)
    return re.sub(r"\s+", " ", tex).strip()


def transcribe(text: str) -> dict[str, str]:
    start = text.index("### End-Effector Position")
    jac = text.index("### Jacobian matrix")
    ident = text.index("### Identification Jacobian Matrix")
    entries: dict[str, str] = {}
    position = _clean(text[start + len("### End-Effector Position"):jac])
    parts = re.split(r"\b([XYZ]) =", position)
    for name, expr in zip(parts[1::2], parts[2::2]):
        entries[name] = expr.strip()
    for section, prefix in ((text[jac:ident], "J"), (text[ident:], "Jid")):
        body = _clean(section.split("\n", 1)[1])
        for r, c, expr in re.findall(r"J_\{\((\d)[.,](\d+)\)\} =\s*([^;]*);", body):
            entries[f"{prefix}({r},{c})"] = expr.strip()
    return entries


if __name__ == "__main__":
    for label, expr in transcribe(open(sys.argv[1]).read()).items():
        print(f"{label}\t{expr}")
