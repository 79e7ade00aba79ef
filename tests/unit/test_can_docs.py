"""docs/can.md must show what the DBC and FAULT_BITS say."""

from __future__ import annotations

import re
from pathlib import Path

from fincontroller.can import doc
from fincontroller.can.codec import Codec
from fincontroller.faults import FAULT_BITS

DOC = Path(__file__).resolve().parents[2] / "docs" / "can.md"


def _text() -> str:
    return DOC.read_text(encoding="utf-8")


def test_dbc_tables_in_docs_are_generated_from_the_dbc() -> None:
    text = _text()
    assert doc.replace_tables(text, doc.tables(Codec())) == text, (
        "docs/can.md is out of date: run python -m fincontroller.can.doc --write"
    )


def test_fault_bit_table_in_docs_matches_fault_bits() -> None:
    block = _text().split("<!-- fault-bits:begin -->")[1].split("<!-- fault-bits:end -->")[0]
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \|$", block, flags=re.M)
    assert [(int(i), n) for i, n in rows] == list(enumerate(FAULT_BITS))


def test_frame_bits_formula() -> None:
    # 8-byte frame: 108 bits + 3 IFS = 111 unstuffed; worst case +24 stuff bits (135)
    assert doc.frame_bits(8, worst_case_stuffing=False) == 111
    assert doc.frame_bits(8, worst_case_stuffing=True) == 135
