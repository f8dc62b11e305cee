"""The built-in controllers, one module each; each registers a ``ControllerSpec``
(``common/controllers.py``) when imported. The registry imports every module here."""
