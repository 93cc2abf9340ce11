"""The report of a flown shot: report.py runs a shot (skyrail sim) or reads a recording (skyrail report) and writes the
folder, metrics.json and plots.py's pictures (matplotlib), views.py what each camera saw (a contact sheet, the
visual report), video.py the real-time cut as MP4 and html_report.py the index.html tying it together. Above the
recording (it writes and reads shot.mcap) and the measures."""
