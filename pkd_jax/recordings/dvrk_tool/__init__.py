"""The dVRK gravity-compensation tool's recording folders as the tool wrote them: its file names
(:mod:`.names`), its two layouts and their sweep files (:mod:`.sweeps`), which json is the tool's
(:mod:`.tool_json`) and the direction gap of a sweep's poses (:mod:`.gap`)."""
