"""Marked sections of ``docs/results.md``: each paper table sits between two marker comments,
so that ``python -m grf_train.results --only table4,...`` can regenerate it in place and leave
every other byte of the file as it was; and hand-kept blocks (figures the pipeline does not
measure), which a full regeneration carries over."""

from __future__ import annotations

import re

#: The paper-table sections, in the order a full regeneration writes them.
PAPER_SECTIONS = ("table4", "table5", "table6")
#: Headings of the sweep sections that a marked section replaces in a file written before the
#: markers existed.
LEGACY_HEADINGS = {"table4": "## Table 4: stage-1 architectures",
                   "table5": "## Table 5: bridge inputs"}


def begin(name: str) -> str:
    """The comment opening section ``name``."""
    return f"<!-- section:{name} (generated: python -m grf_train.results --only {name}) -->"


def end(name: str) -> str:
    """The comment closing section ``name``."""
    return f"<!-- /section:{name} -->"


def marked(name: str, body: str) -> str:
    """``body`` between the markers of ``name`` (ending with a newline)."""
    return f"{begin(name)}\n{body.rstrip(chr(10))}\n{end(name)}\n"


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with section ``name`` replaced by ``body``: between its markers when present;
    else in place of a legacy sweep heading's section (up to the next ``## `` heading or marked
    section); else
    appended at the end. Bytes outside the section are kept as they were."""
    new = marked(name, body)
    b, e = begin(name), end(name)
    i = text.find(b)
    if i >= 0:
        j = text.find(e, i)
        if j < 0:
            raise ValueError(f"section {name}: opening marker without its closing marker")
        j += len(e)
        if text[j:j + 1] == "\n":
            j += 1
        return text[:i] + new + text[j:]
    head = LEGACY_HEADINGS.get(name)
    if head is not None:
        i = text.find("\n" + head + "\n")
        if i >= 0 or text.startswith(head + "\n"):
            i = i + 1 if i >= 0 else 0
            # The section ends at the next heading or marked section, whichever comes first.
            ends = [k for k in (text.find("\n## ", i + len(head)),
                                text.find("\n<!-- section:", i + len(head))) if k >= 0]
            j = min(ends) + 1 if ends else len(text)
            return text[:i] + new + ("\n" if j < len(text) else "") + text[j:]
    sep = "" if text.endswith("\n\n") or not text else ("\n" if text.endswith("\n") else "\n\n")
    return text + sep + new


#: A hand-kept block: measurements the pipeline does not make (e.g. two builds timed against
#: each other), which a full regeneration carries over from the old document unchanged.
_KEPT = re.compile(r"<!-- kept:([\w-]+)[^>]*-->\n.*?<!-- /kept:\1 -->\n?", re.DOTALL)


def kept_blocks(text: str) -> dict[str, str]:
    """The hand-kept blocks of ``text`` (``<!-- kept:NAME ... -->`` to ``<!-- /kept:NAME -->``),
    by name, each with its markers."""
    return {m.group(1): m.group(0) for m in _KEPT.finditer(text)}


def carry_kept(old: str, new: str) -> str:
    """``new`` with the hand-kept blocks of ``old`` that ``new`` lacks appended at its end, in
    their order in ``old`` (a block ``new`` has itself is left as ``new`` has it)."""
    have = kept_blocks(new)
    for name, block in kept_blocks(old).items():
        if name not in have:
            new = new.rstrip("\n") + "\n\n" + block.rstrip("\n") + "\n"
    return new
