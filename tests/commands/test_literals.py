from dataclasses import dataclass
from typing import Literal

import pytest

from lerobot_restruct.literals import check_literal, check_literal_fields, literal_values

Mode = Literal["strict", "compositional"]


@dataclass
class _Options:
    mode: Mode = "strict"
    maybe: Mode | None = None
    count: int = 3


def test_literal_values_of_plain_and_optional():
    assert literal_values(Mode) == ("strict", "compositional")
    assert literal_values(Mode | None) == ("strict", "compositional")
    with pytest.raises(TypeError):
        literal_values(int)


def test_check_literal_names_field_value_and_choices():
    check_literal("strict", Mode, "replay")
    with pytest.raises(ValueError, match=r"replay must be one of 'strict', 'compositional'; got 'loose'"):
        check_literal("loose", Mode, "replay")


def test_check_literal_fields_checks_every_literal_field():
    check_literal_fields(_Options())
    check_literal_fields(_Options(maybe="compositional"))
    with pytest.raises(ValueError, match=r"opts\.mode must be one of"):
        check_literal_fields(_Options(mode="x"), prefix="opts.")
    with pytest.raises(ValueError, match="maybe must be one of"):
        check_literal_fields(_Options(maybe="x"))
