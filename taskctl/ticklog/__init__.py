"""The tick log: its writer (one JSON record a line), the channels it records, and its views
(text summary, HTML page, MCAP recording, live follow)."""
