"""The browser viewer: static files served by tedi-serve at /viewer (see index.html)."""
