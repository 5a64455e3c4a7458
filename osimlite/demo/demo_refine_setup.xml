<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<MarkerRefinementTool name="demo">
		<model_file>demo_manual.osim</model_file>
		<trials>
			<ik_setup_file>demo_walk_IK_Setup.xml</ik_setup_file>
		</trials>
		<markers>R.Thigh.Upper.Ant R.Thigh.Upper.Post R.Thigh.Lower.Ant R.Thigh.Lower.Post R.Shank.Upper.Ant R.Shank.Upper.Post R.Shank.Lower.Ant R.Shank.Lower.Post L.Thigh.Upper.Ant L.Thigh.Upper.Post L.Thigh.Lower.Ant L.Thigh.Lower.Post L.Shank.Upper.Ant L.Shank.Upper.Post L.Shank.Lower.Ant L.Shank.Lower.Post</markers>
		<objective>least_squares</objective>
		<tilt_weight>0</tilt_weight>
		<method>gradient</method>
		<output_model_file>demo_refined.osim</output_model_file>
		<report_file>demo_refine_report.json</report_file>
		<log_file>demo_refine.log</log_file>
	</MarkerRefinementTool>
</OpenSimDocument>
