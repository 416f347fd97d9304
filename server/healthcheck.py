"""`python -m tedi_server.healthcheck`: exit 0 when the tedi-serve on this machine answers
GET /livez with 200 (the image's HEALTHCHECK). Liveness, not readiness: a draining or full
replica is healthy, and only one whose engine thread died (503) is restarted.

It reads TEDI_PORT itself and imports neither torch nor the settings: it runs every few
seconds next to the server.
"""

from __future__ import annotations

import os
import sys
import urllib.error
import urllib.request


def main() -> int:
    url = f"http://127.0.0.1:{os.environ.get('TEDI_PORT', '8000')}/livez"
    try:
        with urllib.request.urlopen(url, timeout=2) as response:
            return 0 if response.status == 200 else 1
    except (urllib.error.URLError, OSError, ValueError) as err:
        print(f"tedi healthcheck: {url}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
