"""The app's server process: ``harvest app`` runs this file as the Streamlit server itself.

It warms the pages' caches first (app/warmup.py: the missions opened, their queues ordered, their first
frames made), in this very process, so the first page of a server just started costs what a warm
server's does, then hands over to Streamlit's own command line with the arguments it was given
(``server.py run app/main.py --server.port ...``), as ``python -m streamlit`` would.
Python puts this file's folder, app/, first on sys.path, as ``streamlit run app/main.py`` does: the
warm-up imports the pages' modules under the names the pages import them by.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    if os.environ.get("HARVEST_WARMUP", "1") != "0":
        import warmup

        warmup.before_serving()
    from streamlit.web import cli

    sys.argv[0] = "streamlit"
    sys.exit(cli.main(prog_name="streamlit"))
