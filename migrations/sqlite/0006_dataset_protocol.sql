-- Which views a dataset's lift sees and which its evaluation scores (docs/protocol.md §6):
-- 'nrgs' (the paper's: labelled frames held out) or 'langsplat' (every image lifted).
ALTER TABLE datasets ADD COLUMN protocol TEXT NOT NULL DEFAULT 'nrgs'
    CHECK (protocol IN ('nrgs', 'langsplat'));
