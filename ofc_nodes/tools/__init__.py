"""Tools that start, record and attack the ofc nodes: ofc-loop, ofc-compose, the recorder."""
