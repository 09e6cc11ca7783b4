robot name="bad" but not XML {
