"""From yarn curves to a printable solid: printer profiles, sweeping,
clearance checks, export. Imports only from :mod:`knitfab`, never from
:mod:`pipeline`."""
