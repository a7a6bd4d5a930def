# The web frontend (btexec web). Included by the Makefile.
#
#   make web          serve the web view for a running executive (WEB_EXECUTIVE, WEB_LISTEN)
#   make demo-live    the cell, the robot skill server and the web view, re-running the
#                     pick-and-place until Ctrl-C (open the printed URL)
#   make web-test     only the browser tests (Debian's chromium: apt-get install -y chromium)
#   make screenshots  the pages as PNGs in docs/img/ (for docs/web.md)

WEB_LISTEN    ?= 127.0.0.1:8080
WEB_EXECUTIVE ?= 127.0.0.1:50051

.PHONY: web demo-live web-test screenshots

web: install
	$(BIN)/btexec web --listen $(WEB_LISTEN) --executive $(WEB_EXECUTIVE)

demo-live: install
	$(BIN)/python examples/web_demo.py --live --listen $(WEB_LISTEN)

web-test: install
	$(BIN)/python -m pytest -q tests/web

screenshots: install
	$(BIN)/python bench/web_screenshots.py docs/img
