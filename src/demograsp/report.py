"""A self-contained HTML report: figures embedded as base64 PNG, tables, timings.

Opened in any browser from a single file (no external assets, no scripts), so it can be mailed
or archived with the skills it describes.
"""

from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass, field
from pathlib import Path

from demograsp.io import write_text_atomic

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2rem auto;
max-width:1100px;color:#222;line-height:1.45;padding:0 1rem}
h1{font-size:1.7rem;margin-bottom:.2rem} h2{margin-top:2.2rem;border-bottom:2px solid #ddd;
padding-bottom:.2rem} .sub{color:#666;margin-top:0}
figure{margin:1rem 0;text-align:center} figure img{max-width:100%;border:1px solid #ddd;
border-radius:4px} figcaption{color:#555;font-size:.92rem;margin-top:.3rem}
table{border-collapse:collapse;margin:1rem 0;font-size:.92rem} th,td{border:1px solid #ccc;
padding:.3rem .6rem;text-align:right} th{background:#f3f3f3} td:first-child,th:first-child{
text-align:left} .ok{color:#17702a;font-weight:600} .bad{color:#b00020;font-weight:600}
.grid{display:grid;grid-template-columns:repeat(auto-fit,minmax(300px,1fr));gap:1rem;
align-items:start}
.note{background:#f7f7f2;border-left:4px solid #cc9;padding:.5rem 1rem}
"""


def png_data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def figure_png(fig) -> bytes:
    """Render a matplotlib figure to PNG bytes (and close it)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


@dataclass
class Report:
    title: str
    subtitle: str = ""
    parts: list[str] = field(default_factory=list)

    def heading(self, text: str) -> None:
        self.parts.append(f"<h2>{html.escape(text)}</h2>")

    def text(self, text: str, cls: str | None = None) -> None:
        c = f' class="{cls}"' if cls else ""
        self.parts.append(f"<p{c}>{html.escape(text)}</p>")

    def figure(self, image: bytes | str | Path, caption: str = "") -> None:
        """Embed a PNG (bytes or a file path)."""
        png = image if isinstance(image, bytes) else Path(image).read_bytes()
        self.parts.append(f'<figure><img alt="{html.escape(caption)}" src="{png_data_uri(png)}">'
                          f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    def figures(self, items: list[tuple[bytes | str | Path, str]],
                widths: list[int] | None = None) -> None:
        """Several figures side by side (`widths`: relative column widths)."""
        style = "" if not widths else \
            f' style="grid-template-columns:{" ".join(f"{int(w)}fr" for w in widths)}"'
        self.parts.append(f'<div class="grid"{style}>')
        for image, caption in items:
            self.figure(image, caption)
        self.parts.append("</div>")

    def table(self, header: list[str], rows: list[list], caption: str = "") -> None:
        out = ["<table>"]
        if caption:
            out.append(f"<caption>{html.escape(caption)}</caption>")
        out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr>")
        for row in rows:
            cells = []
            for v in row:
                if isinstance(v, bool):
                    cells.append(f'<td class="{"ok" if v else "bad"}">{"yes" if v else "no"}</td>')
                elif isinstance(v, float):
                    cells.append(f"<td>{v:.4g}</td>")
                else:
                    cells.append(f"<td>{html.escape(str(v))}</td>")
            out.append("<tr>" + "".join(cells) + "</tr>")
        out.append("</table>")
        self.parts.append("".join(out))

    def to_html(self) -> str:
        sub = f'<p class="sub">{html.escape(self.subtitle)}</p>' if self.subtitle else ""
        return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<title>{html.escape(self.title)}</title><style>{_CSS}</style></head><body>"
                f"<h1>{html.escape(self.title)}</h1>{sub}" + "\n".join(self.parts)
                + "</body></html>\n")

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        write_text_atomic(path, self.to_html())
        return path
