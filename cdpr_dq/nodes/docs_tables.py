"""
The parameter tables of the node pages in docs/, generated from the nodes' ParameterSpecs.

A page holds ``<!-- parameters: NODE -->`` ... ``<!-- end parameters -->``; :func:`synced`
returns the page with each such block rewritten from :data:`TABLES` (``python -m
cdpr_dq.nodes.docs_tables docs/*.md`` rewrites the files; test/test_docs.py fails when a page
is out of date).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from cdpr_dq.nodes import fk_node, sim_node, trajectory_node
from cdpr_dq.nodes.params import markdown_table

TABLES = {'fk_node': fk_node.ALL_PARAMETERS, 'sim_node': sim_node.ALL_PARAMETERS,
          'trajectory_node': trajectory_node.PARAMETERS}
"""Each documented node's parameter table, by executable name."""

BLOCK = re.compile(r'(<!-- parameters: (\w+) -->\n)(.*?)(<!-- end parameters -->)', re.DOTALL)


def synced(text: str) -> str:
    """Return ``text`` with every parameter block regenerated (KeyError for an unknown node)."""
    return BLOCK.sub(lambda m: m.group(1) + markdown_table(TABLES[m.group(2)]) + m.group(4),
                     text)


def main(paths: list) -> int:
    """Rewrite the parameter blocks of the files ``paths``; return 0."""
    for path in map(Path, paths):
        text = path.read_text()
        if synced(text) != text:
            path.write_text(synced(text))
            print(f'{path}: parameter tables rewritten')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
