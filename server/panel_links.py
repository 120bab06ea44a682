"""The panel links the demo prints. The login page (``web/js/login.js``) routes a link that
names a session by its ``page`` parameter: ``operator`` (the default) opens the operator's
panel, ``experimenter`` the experimenter's page showing that session."""

from __future__ import annotations

from urllib.parse import urlencode

PAGES = ("operator", "experimenter")


def panel_link(base: str, token: str, session_id: str, page: str = "operator") -> str:
    """``base/?session=..&page=..#token=..``; ``page`` is one of :data:`PAGES`. The token
    rides in the fragment: browsers never send it, so no access log can hold it."""
    if page not in PAGES:
        raise ValueError(f"page: {page!r} is not one of {', '.join(PAGES)}")
    query = urlencode({"session": session_id, "page": page})
    return f"{base}/?{query}#{urlencode({'token': token})}"
