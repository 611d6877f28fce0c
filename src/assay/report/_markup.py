"""The pieces of the report page's HTML: escaped text, numbers as the certificate writes them,
table cells, tables, notes and embedded PNG figures.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _num(value: Any) -> str:
    """A number as the certificate writes it (`certificate._number`: 3 significant digits,
    "infinite"), a count with thousands separators, n/a for none, yes/no for a flag."""
    from assay.certify.certificate import _number

    if value is None:
        return "n/a"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return f"{int(value):,}"
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "NaN" if math.isnan(x) else _number(x)


def _compact(value: Any) -> str:
    """A JSON value as short text, its numbers through `_num` (integers without separators:
    key data and indices)."""
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_compact(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_compact(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return str(int(value))
    return _num(value)


def _cell(value: Any) -> str:
    if isinstance(value, int | float | np.number) and not isinstance(value, bool):
        return f'<td class="num">{_e(_num(value))}</td>'
    if value is None or isinstance(value, bool):
        return f"<td>{_e(_num(value))}</td>"
    if isinstance(value, _Raw):
        return f"<td>{value.html}</td>"
    if isinstance(value, list | tuple | dict):
        return f"<td><code>{_e(_compact(value))}</code></td>"
    return f"<td>{_e(value)}</td>"


class _Raw:
    """HTML built here (already escaped), to put in a table cell as it is."""

    def __init__(self, markup: str) -> None:
        self.html = markup


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]], caption: str | None = None) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in rows)
    cap = f"<caption>{_e(caption)}</caption>" if caption else ""
    return (
        f'<div class="table-wrap"><table>{cap}<thead><tr>{head}</tr></thead>'
        f"<tbody>{body}</tbody></table></div>"
    )


def _pairs(rows: Iterable[tuple[str, Any]]) -> str:
    body = "".join(f'<tr><th scope="row">{_e(k)}</th>{_cell(v)}</tr>' for k, v in rows)
    return f'<div class="table-wrap"><table class="pairs"><tbody>{body}</tbody></table></div>'


def _note(text: str, kind: str = "note") -> str:
    return f'<p class="{kind}">{_e(text)}</p>'


def _png(data: bytes, alt: str) -> str:
    encoded = base64.b64encode(data).decode("ascii")
    return f'<img src="data:image/png;base64,{encoded}" alt="{_e(alt)}">'


def _figure_png(figure: Any) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _figure(data: bytes, caption: str) -> str:
    return f"<figure>{_png(data, caption)}<figcaption>{_e(caption)}</figcaption></figure>"
