"""The viser web viewer: the server and scene (``server``), the feeds from a live loop or a
recorded run (``feeds``), and the geometry it draws (``geometry``). viser is imported only here."""
