"""Links and session views in a real browser (tests/test_web_support.py): the links the demo
prints open their pages, and a finished session shows what was recorded, not live presence."""

from __future__ import annotations

import pytest
from test_web_support import EXP, OP, Stack, Tab, screenshot

from server.panel_links import panel_link

pytestmark = [pytest.mark.slow, pytest.mark.browser]


def test_demo_links_open_their_pages(stack: Stack, tab: Tab) -> None:
    # Issue #16: the printed "experimenter:" link opened the operator's panel.
    sid = stack.new_session()
    page = tab.page
    page.goto(panel_link(stack.server.url, EXP, sid, "experimenter"))
    page.wait_for_url(f"**/experimenter.html?session={sid}", timeout=10000)
    page.wait_for_selector(f'tr.current[data-session="{sid}"]', timeout=10000)
    page.wait_for_selector("#plots-card:not(.hidden)", timeout=10000)
    assert sid[:8] in (page.text_content("#plots-id") or "")
    screenshot(page, "experimenter-link")
    page.goto(panel_link(stack.server.url, OP, sid))
    page.wait_for_url(f"**/operator.html?session={sid}", timeout=10000)
    page.wait_for_function("() => window.cnrPanel && window.cnrPanel.session", timeout=10000)
    tab.check_console()


def test_panel_link_names_a_known_page() -> None:
    with pytest.raises(ValueError, match="page"):
        panel_link("http://x", "t", "s", "admin")
