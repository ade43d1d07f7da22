"""The public API: ``idbf_lr.__all__`` is the table of docs/api.md, small, and each name lives where it says."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest

import idbf_lr

PAGE = Path(__file__).resolve().parents[1] / "docs" / "api.md"
ROW = re.compile(r"^\| `([A-Za-z_]\w*)` \| `([\w.]+)` \| .+ \|$")


def api_table() -> dict[str, str]:
    """{name: module} of the rows of docs/api.md's table."""
    return {m.group(1): m.group(2) for m in map(ROW.match, PAGE.read_text().splitlines()) if m}


def test_the_api_table_lists_exactly_the_top_level_names():
    public = [name for name in idbf_lr.__all__ if name != "__version__"]
    assert list(api_table()) == public  # the same names, in the same order
    assert 15 <= len(public) <= 20  # what a user of the README needs, not every class of the package


@pytest.mark.parametrize("name", [name for name in idbf_lr.__all__ if name != "__version__"])
def test_each_public_name_is_defined_in_the_module_the_table_gives(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # a public name never warns
        value = getattr(idbf_lr, name)
    assert value.__module__ == api_table()[name]


def test_a_name_that_left_the_top_level_still_resolves_with_a_warning_naming_its_module():
    from idbf_lr.filters.qp import BarrierQP

    assert "BarrierQP" not in idbf_lr.__all__ and "BarrierQP" not in dir(idbf_lr)
    with pytest.warns(DeprecationWarning, match="import it from idbf_lr.filters.qp"):
        assert idbf_lr.BarrierQP is BarrierQP
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        idbf_lr.NoSuchName  # noqa: B018
