"""What every page of the package shares: its style sheet and HTML escaping."""

from __future__ import annotations

import html
from typing import Any

__all__ = ["STYLE", "escape"]

STYLE = """
body{font:14px/1.45 system-ui,sans-serif;margin:0;color:#1b1b1b;background:#fafafa}
header{padding:12px 20px;background:#20303c;color:#fff}
header h1{font-size:18px;margin:0 0 4px} header p{margin:2px 0}
main{padding:8px 20px 40px}
section.step{background:#fff;border:1px solid #ddd;border-radius:6px;margin:14px 0;padding:10px 14px}
section.step.current{border-color:#2a7ae2;box-shadow:0 0 0 2px #2a7ae233}
section.step h2{font-size:15px;margin:0 0 8px}
.views{display:flex;flex-wrap:wrap;gap:8px}
img.map{max-width:100%;border:1px solid #ddd} img.map-step{width:260px;float:right;margin-left:8px}
figure{margin:0;width:180px} figure img{width:180px;height:auto;display:block;border-radius:3px}
figcaption{font-size:12px;color:#444} .tags{color:#666;font-size:12px}
table{border-collapse:collapse;margin:6px 0} td,th{border:1px solid #ddd;padding:2px 6px;text-align:left;vertical-align:top}
.problem{background:#fff0f0;border-left:4px solid #d33;padding:4px 8px;margin:6px 0}
.note{color:#555} .warn{background:#fff8e1;border-left:4px solid #e0a800;padding:4px 8px}
pre{white-space:pre-wrap;word-break:break-word;background:#f4f4f4;padding:6px;margin:4px 0}
.status-Completed{background:#d9f2dd} .status-In\\ Progress{background:#fff3c4} .status-Not\\ Started{background:#eee}
nav.keys{font-size:12px;color:#ccc}
"""


def escape(value: Any) -> str:
    """``value`` as HTML text (quotes escaped too, so it is safe in an attribute)."""
    return html.escape(str(value), quote=True)
