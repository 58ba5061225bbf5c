"""A small document model rendered to Markdown and to self-contained HTML (figures embedded).

Examples
--------
>>> doc = Document("Title")
>>> doc.para("Hello.")
>>> doc.table(["a", "b"], [[1, 2]])
>>> "| a | b |" in doc.markdown()
True
>>> "<table>" in doc.html({})
True
"""

from __future__ import annotations

import base64
import html as _html
import re

__all__ = ["Document", "text_table"]

_CSS = """
body { font-family: -apple-system, Segoe UI, Helvetica, Arial, sans-serif; max-width: 1100px;
       margin: 2em auto; padding: 0 1em; line-height: 1.45; color: #222; }
h1, h2, h3 { line-height: 1.2; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.92em; }
th, td { border: 1px solid #bbb; padding: 4px 8px; vertical-align: top; text-align: left; }
th { background: #f0f0f0; }
td.agree { background: #e3f5e1; } td.differ { background: #fbe3e1; } td.partly { background: #fdf3d8; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.92em; color: #444; margin-top: 0.4em; }
code { background: #f4f4f4; padding: 0 3px; border-radius: 3px; }
"""


def _inline_html(text: str) -> str:
    out = _html.escape(str(text))
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)
    return out


def _cell_md(value) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")


def text_table(headers, rows) -> str:
    """A plain-text table for a terminal: columns padded to their widest cell, numbers right
    aligned, ``None`` shown as ``-``.

    Examples
    --------
    >>> print(text_table(["what", "up to"], [["loss", 0.1], ["delay", None]]))
    what   up to
    loss     0.1
    delay      -
    """
    cells = [[str(h) for h in headers]]
    cells += [["-" if v is None else (f"{v:g}" if isinstance(v, float) else str(v)) for v in r]
              for r in rows]
    numeric = [all(isinstance(r[j], (int, float)) or r[j] is None for r in rows)
               for j in range(len(headers))]
    widths = [max(len(c[j]) for c in cells) for j in range(len(headers))]
    lines = ["  ".join(c[j].rjust(widths[j]) if numeric[j] else c[j].ljust(widths[j])
                       for j in range(len(headers))).rstrip() for c in cells]
    return "\n".join(lines)


class Document:
    """An ordered list of blocks: headings, paragraphs, lists, tables and figures."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.blocks: list[tuple] = []

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("h", level, text))

    def para(self, text: str) -> None:
        self.blocks.append(("p", text))

    def bullets(self, items) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, headers, rows, classes=None) -> None:
        """``classes``: optional per-row CSS class for the last cell (HTML only)."""
        self.blocks.append(("table", list(headers), [list(r) for r in rows], classes))

    def figure(self, filename: str, caption: str) -> None:
        self.blocks.append(("fig", filename, caption))

    def figures(self) -> list[str]:
        return [b[1] for b in self.blocks if b[0] == "fig"]

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            if b[0] == "h":
                out += ["#" * b[1] + " " + b[2], ""]
            elif b[0] == "p":
                out += [b[1], ""]
            elif b[0] == "ul":
                out += [f"- {item}" for item in b[1]] + [""]
            elif b[0] == "table":
                out.append("| " + " | ".join(_cell_md(h) for h in b[1]) + " |")
                out.append("|" + "---|" * len(b[1]))
                out += ["| " + " | ".join(_cell_md(c) for c in row) + " |" for row in b[2]]
                out.append("")
            elif b[0] == "fig":
                out += [f"![{b[2]}]({b[1]})", "", f"*{b[2]}*", ""]
        return "\n".join(out)

    def html(self, images: dict[str, bytes]) -> str:
        """Self-contained HTML: every figure is embedded as a data URI."""
        out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
               f"<title>{_html.escape(self.title)}</title>", f"<style>{_CSS}</style>",
               "</head><body>", f"<h1>{_html.escape(self.title)}</h1>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{_inline_html(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{_inline_html(b[1])}</p>")
            elif b[0] == "ul":
                out.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in b[1])
                           + "</ul>")
            elif b[0] == "table":
                _, headers, rows, classes = b
                out.append("<table><tr>" + "".join(f"<th>{_inline_html(h)}</th>"
                                                   for h in headers) + "</tr>")
                for i, row in enumerate(rows):
                    cells = [f"<td>{_inline_html(c)}</td>" for c in row]
                    if classes:
                        cells[-1] = f"<td class=\"{classes[i]}\">{_inline_html(row[-1])}</td>"
                    out.append("<tr>" + "".join(cells) + "</tr>")
                out.append("</table>")
            elif b[0] == "fig":
                data = images.get(b[1])
                src = ("data:image/png;base64," + base64.b64encode(data).decode()) if data else ""
                out.append(f"<figure><img alt=\"{_html.escape(b[2])}\" src=\"{src}\">"
                           f"<figcaption>{_inline_html(b[2])}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out)
