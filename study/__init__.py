"""Qt-free study layer: protocol, participant records, questionnaires, run loop, metrics, stats."""
