"""Stage 6, the study: subjects, calibrations, trials and results in an SQLite database, the trial service that
owns a trial from arming to filing, and the subject reports."""
