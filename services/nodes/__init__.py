"""The fleet's processes, one module each: its settings, its Node and ``parser``/``main``
(``limitrace run NAME``). The algorithms they host live in :mod:`racing`; DESIGN §4 lists
what each one publishes and subscribes to."""
