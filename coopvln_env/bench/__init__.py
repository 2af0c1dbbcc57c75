"""`coopvln bench env`: the env against a naive reference and a memcpy yardstick."""
