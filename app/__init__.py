"""The application: main window, wiring, worker threads and the ``swarm-study`` CLI."""
