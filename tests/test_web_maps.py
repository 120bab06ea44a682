"""The experimenter's maps card in real Chromium: a refused file's problems by field, an
uploaded map drawn in the list, solved in the background, and a session created on it."""

from __future__ import annotations

from pathlib import Path

from playwright.sync_api import expect
from test_web_support import EXP, Stack, Tab, screenshot

from maps.generate import generate_map
from maps.loader import dump_map_yaml


def test_a_map_uploaded_in_the_page_is_checked_drawn_solved_and_used(
        stack: Stack, tab: Tab, tmp_path: Path) -> None:
    page = tab.page
    page.goto(f"/experimenter.html#token={EXP}")
    bad = tmp_path / "mine.yaml"
    bad.write_text("format: cnr-map/1\nname: mine\n")
    page.set_input_files("#map-file", str(bad))
    page.click("#map-upload button[type=submit]")
    problems = page.locator("#map-problems li")
    expect(problems.first).to_be_visible(timeout=10000)
    assert "rooms" in " ".join(problems.all_inner_texts())
    expect(page.locator("#map-msg")).to_contain_text("mine.yaml was not accepted")

    world = generate_map(5, seed=4, cycles=1)
    good = tmp_path / "annex.yaml"
    good.write_text(dump_map_yaml(world).replace(f"name: {world.name}", "name: annex", 1))
    page.set_input_files("#map-file", str(good))
    page.click("#map-upload button[type=submit]")
    expect(page.locator("#map-msg")).to_contain_text("Map annex (5 rooms) added", timeout=10000)
    expect(problems).to_have_count(0)
    tile = page.locator('.map-tile[data-map="annex"]')
    expect(tile).to_be_visible(timeout=10000)
    tile.locator("img").evaluate("img => img.decode()")
    assert tile.locator("img").evaluate("img => img.naturalWidth") > 200
    # Solved in the background at the stack's tiny settings; the chip follows it.
    expect(tile.locator(".chip")).to_have_text("POMDP policy", timeout=240000)
    screenshot(page, "experimenter-maps")

    page.select_option("#map-select", "annex")
    page.locator("#create [name=start]").uncheck()
    page.click("#create button[type=submit]")
    expect(page.locator("#create-msg")).to_contain_text("(annex, both)", timeout=10000)
    sid = page.locator("#create-msg").inner_text().split()[2]
    s = stack.api.get(f"/sessions/{sid}").json()
    assert s["map"] == "annex" and s["planner"] == "hierarchical"
    tab.check_console(allowed=("status of 422",))  # the refused upload, shown above
