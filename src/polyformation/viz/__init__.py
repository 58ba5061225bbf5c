"""Pictures and documents made from result objects: figures, animations, the HTML viewer and
the Markdown/HTML report writer. Nothing here steps robots."""
