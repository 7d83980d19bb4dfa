# The depth nodelet (issue 5): filled in by its implementation.
