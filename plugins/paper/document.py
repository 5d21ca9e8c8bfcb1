"""A small document model rendered to Markdown and to one self-contained HTML page, so both
forms of the report carry exactly the same content.

Text may use `code` and **bold**; everything else is escaped for the target format.
"""

from __future__ import annotations

import html
import re
from dataclasses import dataclass, field

VERDICT_CLASSES = {"holds": "holds", "does not hold": "fails", "not comparable": "na"}


@dataclass
class Heading:
    text: str
    level: int = 2


@dataclass
class Paragraph:
    text: str


@dataclass
class Bullets:
    items: list[str]


@dataclass
class Grid:
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)


@dataclass
class Figure:
    """An image: `link` is the file the Markdown points to, `uri` the same image as a data
    URI, inlined in the HTML."""

    link: str
    uri: str
    caption: str


Block = Heading | Paragraph | Bullets | Grid | Figure


# ----------------------------------------------------------------------------- markdown


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_alt(text: str) -> str:
    return re.sub(r"[`*\[\]]", "", text)


def to_markdown(blocks: list[Block]) -> str:
    out: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            out += ["#" * block.level + " " + block.text, ""]
        elif isinstance(block, Paragraph):
            out += [block.text, ""]
        elif isinstance(block, Bullets):
            out += [f"- {item}" for item in block.items] + [""]
        elif isinstance(block, Figure):
            out += [f"![{_md_alt(block.caption)}]({block.link})", "", f"_{block.caption}_", ""]
        else:
            out.append("| " + " | ".join(_md_cell(h) for h in block.header) + " |")
            out.append("|" + "---|" * len(block.header))
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in block.rows]
            out.append("")
            out += [f"_{_md_cell(n)}_" for n in block.notes]
            if block.notes:
                out.append("")
    return "\n".join(out).rstrip() + "\n"


# ----------------------------------------------------------------------------- html

_CODE = re.compile(r"`([^`]+)`")
_BOLD = re.compile(r"\*\*(.+?)\*\*")

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 80rem; margin: 2rem auto;
       padding: 0 1rem; line-height: 1.45; color: #1b1b1b; }
table { border-collapse: collapse; margin: 0.5rem 0 1rem; font-size: 0.85rem; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.45rem; text-align: left;
         vertical-align: top; }
th { background: #f3f3f3; }
code { background: #f3f3f3; padding: 0 0.2rem; }
.holds { background: #dff3df; }
.fails { background: #f8dcdc; }
.na { background: #eeeeee; }
.note { font-size: 0.8rem; color: #555; }
.wide { overflow-x: auto; }
figure { margin: 0.5rem 0 1.5rem; }
figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.8rem; color: #555; }
"""


def _inline(text: str) -> str:
    out = html.escape(text, quote=False)
    out = _CODE.sub(r"<code>\1</code>", out)
    return _BOLD.sub(r"<strong>\1</strong>", out)


def _td(text: str, tag: str = "td") -> str:
    css = VERDICT_CLASSES.get(text)
    attr = f' class="{css}"' if css else ""
    return f"<{tag}{attr}>{_inline(text)}</{tag}>"


def to_html(blocks: list[Block], title: str) -> str:
    body: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            body.append(f"<h{block.level}>{_inline(block.text)}</h{block.level}>")
        elif isinstance(block, Paragraph):
            body.append(f"<p>{_inline(block.text)}</p>")
        elif isinstance(block, Bullets):
            body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in block.items)
                        + "</ul>")
        elif isinstance(block, Figure):
            alt = html.escape(_md_alt(block.caption))
            body.append(f'<figure><img src="{block.uri}" alt="{alt}">'
                        f"<figcaption>{_inline(block.caption)}</figcaption></figure>")
        else:
            head = "".join(_td(h, "th") for h in block.header)
            rows = "".join("<tr>" + "".join(_td(c) for c in row) + "</tr>"
                           for row in block.rows)
            body.append(f'<div class="wide"><table><thead><tr>{head}</tr></thead>'
                        f"<tbody>{rows}</tbody></table></div>")
            body += [f'<p class="note">{_inline(n)}</p>' for n in block.notes]
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
        + "\n".join(body) + "\n</body>\n</html>\n"
    )
