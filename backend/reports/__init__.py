"""Reports: score tables (Markdown, CSV, LaTeX, JSON strings) and matplotlib figures in the
style of the paper. Writing them to files is backend.formats.report_files' job."""
