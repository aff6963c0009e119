"""Ground-station experience: live terminal view, live Foxglove, progress bars, run reports, batch runs.

``model`` holds the state a view shows (testable without a terminal); ``tui`` draws it with curses;
``live`` attaches the view to a running command; ``foxglove_live`` serves the log topics over a
WebSocket; ``report`` renders the plots of a run; ``batch`` runs randomized scenarios in parallel.
"""
