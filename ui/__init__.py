"""Browser studio (viser). The only package in the repo that imports viser."""
