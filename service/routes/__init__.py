"""The HTTP routes, a router per resource; :func:`service.app.create_app` puts them together."""
