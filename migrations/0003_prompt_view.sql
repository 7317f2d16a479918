-- The view a job's prompt annotates (0: view 0, the view the scan's views.json suggests).
ALTER TABLE jobs ADD COLUMN prompt_view INTEGER NOT NULL DEFAULT 0;
