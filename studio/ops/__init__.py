"""The operator's tools on a running studio: monitor.py (skyrail monitor, a live table of every drone), setcmd.py
(skyrail set, the live edits as queries to an agent, and the cut's take and hand-back), token_watch.py (who holds
the token, for the monitor and the director) and certs.py (skyrail certs, a secured studio's CA and certificates,
which the demo makes too). They import only protocol: no other room of studio."""
