"""Studies as data: each a package holding its study file, published values and report writer."""
