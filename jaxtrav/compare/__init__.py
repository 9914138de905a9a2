"""Every method side by side: the comparison and its report (``report.py``) and the one offline grader
against the annotator (``offline.py``). Above the agents and the baseline, whose policies it runs."""
