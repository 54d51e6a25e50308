"""Inspection: Structure-from-Motion and dense reconstruction of tunnel imagery, and the pure
geometry of inspection: image selection by overlap (:mod:`.selection`), cross-sections against
the design profile (:mod:`.sections`) and ground-truth comparison (:mod:`.groundtruth`)."""
