"""The usdview plugin: a "Somigliana" menu over :mod:`usd_somigliana.usd.preview`.

Imported only by usdview (which has ``pxr.Usdviewq`` and Qt; the usd-core wheel has neither):
the schema's ``plugInfo.json`` declares :class:`SomiglianaPluginContainer`, so the same
``PXR_PLUGINPATH_NAME`` that registers the schema loads the menu. Everything it does is a
call of the headless, tested functions of :mod:`usd_somigliana.usd.preview` and
:mod:`usd_somigliana.usd.inspection`; this module holds only the Qt and usdview glue, through
the documented ``usdviewApi`` (``stage``, ``frame``, ``selectedPrims``, ``qMainWindow``,
``statusMessage``) and ``PluginContainer`` interfaces.
"""

from __future__ import annotations

from pxr import Tf
from pxr.Usdviewq.plugin import PluginContainer
from pxr.Usdviewq.qt import QtCore, QtWidgets

from .usd.inspection import inspect_influence, inspect_outside
from .usd.preview import PREVIEW_PARAMETERS, LivePreview, check_lines
from .usd.read import bound_prims
from .util.colors import CATEGORY_COLORS, ramp, srgb_to_linear

#: How often the live preview looks at usdview's current frame (milliseconds).
POLL_MS = 100


class _State:
    preview: LivePreview | None = None
    timer = None


def _selected_bound(api) -> list:
    bound = {p.GetPath() for p in bound_prims(api.stage)}
    chosen = [p.GetPath() for p in api.selectedPrims if p.GetPath() in bound]
    return chosen or sorted(bound)


def _preview(api) -> LivePreview:
    if _State.preview is None or _State.preview.stage is not api.stage:
        _State.preview = LivePreview(api.stage, _selected_bound(api))
    return _State.preview


def toggle_live_preview(api) -> None:
    """Start or stop the live preview of the selected bound prims (or all)."""
    if _State.timer is not None:
        _State.timer.stop()
        _State.timer = None
        if _State.preview is not None:
            _State.preview.stop()
            _State.preview = None
        api.statusMessage("Somigliana: live preview off")
        return
    preview = _preview(api)

    def follow():
        frame = float(api.frame.GetValue())
        if preview.frame != frame:
            preview.update(frame)

    _State.timer = QtCore.QTimer(api.qMainWindow)
    _State.timer.timeout.connect(follow)
    _State.timer.start(POLL_MS)
    follow()
    api.statusMessage(f"Somigliana: live preview of {len(preview.prims)} prim(s)")


def edit_parameters(api) -> None:
    """A dialog for nu, bulge and blend, written as session-layer overrides."""
    preview = _preview(api)
    dialog = QtWidgets.QDialog(api.qMainWindow)
    dialog.setWindowTitle("Somigliana preview parameters")
    form = QtWidgets.QFormLayout(dialog)
    boxes = {}
    for name, low, high, step in zip(PREVIEW_PARAMETERS, (-0.99, 0.0, 0.0), (0.49, 10.0, 1.0),
                                     (0.05, 0.1, 0.1)):
        box = QtWidgets.QDoubleSpinBox(dialog)
        box.setRange(low, high)
        box.setSingleStep(step)
        box.setDecimals(3)
        form.addRow(name, box)
        boxes[name] = box
    buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.Ok
                                         | QtWidgets.QDialogButtonBox.Cancel)
    buttons.accepted.connect(dialog.accept)
    buttons.rejected.connect(dialog.reject)
    form.addRow(buttons)
    if dialog.exec_():
        preview.set_parameters(**{name: box.value() for name, box in boxes.items()})
        preview.update(float(api.frame.GetValue()))


def show_influence(api) -> None:
    """Colour the selected bound prim by the influence of cage vertices typed in."""
    preview = _preview(api)
    text, ok = QtWidgets.QInputDialog.getText(api.qMainWindow, "Somigliana influence",
                                              "cage vertex indices (3 or 3,7,12):")
    if not ok or not preview.prims:
        return
    path = preview.prims[0]
    vertices = [int(v) for v in text.split(",") if v.strip()]
    values = inspect_influence(api.stage.GetPrimAtPath(path), vertices)
    preview.show(path, values, ramp(values, float(values.min()), float(values.max())))
    api.statusMessage(f"Somigliana: influence on {path}, {values.min():.3g} to "
                      f"{values.max():.3g}")


def show_outside(api) -> None:
    """Colour the selected bound prim's points bound outside, on or in an overlap."""
    preview = _preview(api)
    if not preview.prims:
        return
    path = preview.prims[0]
    category, distance = inspect_outside(api.stage.GetPrimAtPath(path))
    preview.show(path, distance, srgb_to_linear(CATEGORY_COLORS[category]))
    api.statusMessage(f"Somigliana: {int((category > 0).sum())} points of {path} not "
                      f"strictly inside the cage")


def check_bindings(api) -> None:
    """Print the check of the selected bindings (or all) and sum it up in the status bar."""
    lines = check_lines(api.stage, _selected_bound(api))
    for line in lines:
        print(line)
    summary = lines[-1] if len(lines) == 1 else f"{len(lines)} problems (see the console)"
    api.statusMessage(f"Somigliana: {summary}")


class SomiglianaPluginContainer(PluginContainer):
    """The "Somigliana" menu."""

    def registerPlugins(self, plugRegistry, usdviewApi):
        commands = (("togglePreview", "Live preview (toggle)", toggle_live_preview),
                    ("parameters", "Preview parameters...", edit_parameters),
                    ("influence", "Influence of cage vertices...", show_influence),
                    ("outside", "Points outside the cage", show_outside),
                    ("check", "Check selected bindings", check_bindings))
        self._commands = [plugRegistry.registerCommandPlugin(
            f"SomiglianaPluginContainer.{name}", label, fn) for name, label, fn in commands]

    def configureView(self, plugRegistry, plugUIBuilder):
        menu = plugUIBuilder.findOrCreateMenu("Somigliana")
        for command in self._commands:
            menu.addItem(command)


Tf.Type.Define(SomiglianaPluginContainer)
