"""Language over the map: scene questions, LLM waypoints checked and ordered, paths, coverage.

Modules: ``grid`` (occupancy grid from the floor grid, walls and objects), ``paths``
(A*, smoothing, segment checks), ``tour`` (ordering), ``coverage`` (LLM-free
coverage and object-goal tours), ``llm`` (OpenAI / Gemini clients), ``replies``
(schema and tolerant parser), ``context`` (the map text and prompts), ``validate``
(checks and repairs), ``plan`` (the whole plan and its files), ``outputs`` (file
writers, plan.png), ``simulate`` (coverage simulation in the synthetic worlds),
``fake_llm`` (local protocol servers for tests). See ``docs/planning.md``.
"""
