"""The lowest layer: what every other layer uses and that knows nothing of cages.

Argument checks and :class:`~usd_somigliana.util.checks.ParameterError` (:mod:`.checks`),
termination signals as exceptions (:mod:`.signals`), atomic file output (:mod:`.atomic`),
words for messages (:mod:`.text`), progress bars (:mod:`.progress`), memory figures
(:mod:`.memory`), the schema plugin's folder (:mod:`.plugin_path`) and the library's named
numerical tolerances (:mod:`.tolerances`). Imports only the standard library and numpy.
"""
