<?xml version="1.0" encoding="UTF-8" ?>
<!-- Both stages of A01 in one file: python -m osimlite.refine docs/examples/A01_stages.xml
     (the same as giving the two stage files on the command line). -->
<OpenSimDocument Version="40000">
	<MarkerRefinementTool name="A01_two_stages">
		<stages>
			<stage_file>A01_stage1.xml</stage_file>
			<stage_file>A01_stage2.xml</stage_file>
		</stages>
	</MarkerRefinementTool>
</OpenSimDocument>
