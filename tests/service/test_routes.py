"""No route's meaning depends on the order the routers define them in."""

import re

from service.app import GUARDED, OPEN


def test_every_url_has_one_route_whatever_the_order():
    routes = [route for router in (*GUARDED, *OPEN) for route in router.routes]
    assert len(routes) > 30
    for route in routes:
        for job_id in ("0123456789abcdef0123", "not-a-hash"):  # a malformed id still reaches its route (422)
            url = re.sub(r"\{[xyz]\}", "1", route.path_format.replace("{job_id}", job_id))
            matched = {r.path_format for r in routes if r.path_regex.match(url)}
            assert matched == {route.path_format}, url
