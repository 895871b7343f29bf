"""Drawing a derivation as the paper's Figure 2 does: words on top, each lexical item's
category and logical form under its words, then one underline per combination with the rule
and the result (Steedman's notation). Skipped words carry no category."""

from __future__ import annotations


def _leaves(d):
    if not d.children:
        return [d]
    out = []
    for c in d.children:
        out += _leaves(c)
    return out


def draw_derivation(d) -> str:
    leaves = _leaves(d)
    cols, x = [], 0
    for leaf in leaves:
        w = " ".join(leaf.words)
        width = max(len(w), len(leaf.category or "(skip)"), len(str(leaf.logical_form or ""))) + 3
        cols.append((x, width))
        x += width
    pos = {id(l): i for i, l in enumerate(leaves)}
    lines = ["".join(" ".join(l.words).ljust(w) for l, (_, w) in zip(leaves, cols)),
             "".join(("-" * (w - 3) if l.category else "").ljust(w) for l, (_, w) in zip(leaves, cols)),
             "".join((l.category or "(skip)").ljust(w) for l, (_, w) in zip(leaves, cols)),
             "".join(str(l.logical_form or "").ljust(w) for l, (_, w) in zip(leaves, cols))]

    def span(node):
        ls = _leaves(node)
        return pos[id(ls[0])], pos[id(ls[-1])]

    def visit(node):
        if not node.children:
            return
        for c in node.children:
            visit(c)
        if node.rule in ("skip>", "<skip", "skip"):
            return  # attaching a skipped word changes nothing
        a, b = span(node)
        start, end = cols[a][0], cols[b][0] + cols[b][1] - 3
        lines.append(" " * start + "-" * max(end - start, 3) + f" {node.rule}")
        lines.append(" " * start + f"{node.category} : {node.logical_form}")

    visit(d)
    return "\n".join(line.rstrip() for line in lines)
