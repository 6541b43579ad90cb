"""The whole console (``ConsoleApp``: window, stack, controller) running on a CT, for tests
that need what a user starts rather than a window and a stack put together by hand."""

from contextlib import contextmanager


@contextmanager
def running_console(qtbot, cfg, session_folder, ct):
    """``ConsoleApp`` on ``cfg`` and ``ct`` (a ``LoadedCT``), started and running; shut down
    (window, stack, VTK context) on leaving."""
    from console.app import ConsoleApp, make_app

    make_app()
    capp = ConsoleApp(cfg, session_folder=session_folder, ct=ct)
    qtbot.addWidget(capp.win)
    capp.start()
    try:
        assert capp.wait_until_running(60)
        yield capp
    finally:
        capp.win.close()
        capp.shutdown()
        capp.win.view3d.close_vtk()
