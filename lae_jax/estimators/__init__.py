"""The paper's acceleration estimators: ND, the LAE and the combined rule (paper), and the LAE gain mappings with the Jury check (gains)."""
