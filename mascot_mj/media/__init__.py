"""Stage 4: what a person looks at (GL backend choice, offscreen video, matplotlib figures)."""
