"""Coverage-guided fuzzing of every entry point that takes untrusted bytes (docs/FUZZING.md)."""
