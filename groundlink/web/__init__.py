"""The commander's map: the ground link's live picture in a web page (issue 16).

Served by the ground link itself when ``[web] enabled = true`` (groundlink.web.config), on its own
thread and event loop (groundlink.web.server, aiohttp), from the picture the ground link's loop keeps
(groundlink.web.picture) and its record (read-only, for a vehicle's history). Layers as in the rest of
the package:

- pure: ``picture.py`` (the live state and its compact JSON), ``footprint.py`` (a sensor's ground
  footprint from the UAV's pose and gimbal), ``words.py`` (an alert's evidence in words);
- adapters: ``roads.py`` (the road network from a SUMO ``.net.xml``, sumolib), ``server.py`` (HTTP,
  WebSocket, TLS, login), ``auth.py`` (password hashes, sessions);
- wiring: ``view.py`` (what the ground link's loop calls), ``config.py`` (the ``[web]`` section);
- ``static/``: the page (``index.html``, ``app.js``, ``app.css``) and Leaflet 1.9.4 vendored from npm
  (``static/vendor/leaflet-1.9.4``, with its licence).
"""
