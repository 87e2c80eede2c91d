"""Exports of the results root to other formats: BIDS (docs/design.md section 9)."""
