"""Reading a finished run: the funnel report, the HTML report, the dataset card, export to trainers, inspect."""
