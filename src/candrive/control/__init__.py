"""Control: the go-to-pose state machine and the speed limiter (pure)."""
