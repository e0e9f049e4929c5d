"""Many attacks at once: study specs and the sweep that runs them, records, reports, comparisons with a
published table, portfolios and videos."""
