"""The panel links the demo prints. The login page (``web/js/login.js``) routes a link that
names a session by its ``page`` parameter: ``operator`` (the default) opens the operator's
panel, ``experimenter`` the experimenter's page showing that session."""

from __future__ import annotations

from urllib.parse import urlencode

PAGES = ("operator", "experimenter")


def panel_link(base: str, token: str, session_id: str, page: str = "operator") -> str:
    """``base/?token=..&session=..&page=..``; ``page`` is one of :data:`PAGES`."""
    if page not in PAGES:
        raise ValueError(f"page: {page!r} is not one of {', '.join(PAGES)}")
    return f"{base}/?{urlencode({'token': token, 'session': session_id, 'page': page})}"
