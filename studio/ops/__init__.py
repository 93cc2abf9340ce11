"""The operator's tools on a running studio: monitor.py (skyrail monitor, a live table of every drone), setcmd.py
(skyrail set, the live edits as queries to an agent, and the cut's take and hand-back) and certs.py (skyrail certs,
a secured studio's CA and certificates, which the demo makes too). They import protocol and, for the monitor's
model of the shot flying, the live scene (studio.live): no other room of studio."""
