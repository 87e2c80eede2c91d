"""From the participants' folder to the paper's tables and figures: metrics, statistics, the report, its text and its figures."""
