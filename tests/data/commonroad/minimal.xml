<?xml version="1.0" encoding="UTF-8"?>
<!-- Written by hand (not by pa-compare's exporter) as the smallest CommonRoad 2020a file that
     pa-compare loads: an eastbound road of two lanelets (1 -> 2, 4 m wide, x in [0, 100] m) with a
     yield sign on lanelet 2, and a westbound lanelet 3 beside it (y in [2, 6] m). Planning problem 10
     starts 0.3 m left of lanelet 1's centre line and has lanelet 2 as its goal; planning problem 11
     has a circle as its goal. No vehicle names, no priority sign. -->
<commonRoad commonRoadVersion="2020a" benchmarkID="ZAM_Minimal-1_1_T-1" date="2026-01-15"
            author="hand" affiliation="pa-compare tests" source="hand-crafted" timeStepSize="0.1">
  <location>
    <geoNameId>-999</geoNameId>
    <gpsLatitude>999</gpsLatitude>
    <gpsLongitude>999</gpsLongitude>
  </location>
  <scenarioTags/>
  <lanelet id="1">
    <leftBound>
      <point><x>0</x><y>2</y></point>
      <point><x>50</x><y>2</y></point>
    </leftBound>
    <rightBound>
      <point><x>0</x><y>-2</y></point>
      <point><x>50</x><y>-2</y></point>
    </rightBound>
    <successor ref="2"/>
    <laneletType>urban</laneletType>
  </lanelet>
  <lanelet id="2">
    <leftBound>
      <point><x>50</x><y>2</y></point>
      <point><x>100</x><y>2</y></point>
    </leftBound>
    <rightBound>
      <point><x>50</x><y>-2</y></point>
      <point><x>100</x><y>-2</y></point>
    </rightBound>
    <predecessor ref="1"/>
    <laneletType>urban</laneletType>
    <trafficSignRef ref="4"/>
  </lanelet>
  <lanelet id="3">
    <leftBound>
      <point><x>100</x><y>2</y></point>
      <point><x>0</x><y>2</y></point>
    </leftBound>
    <rightBound>
      <point><x>100</x><y>6</y></point>
      <point><x>0</x><y>6</y></point>
    </rightBound>
    <laneletType>urban</laneletType>
  </lanelet>
  <trafficSign id="4">
    <trafficSignElement>
      <trafficSignID>205</trafficSignID>
    </trafficSignElement>
    <position>
      <point><x>50</x><y>-2.5</y></point>
    </position>
  </trafficSign>
  <planningProblem id="10">
    <initialState>
      <position><point><x>10</x><y>0.3</y></point></position>
      <orientation><exact>0.05</exact></orientation>
      <time><exact>0</exact></time>
      <velocity><exact>5</exact></velocity>
      <yawRate><exact>0</exact></yawRate>
      <slipAngle><exact>0</exact></slipAngle>
    </initialState>
    <goalState>
      <time><intervalStart>10</intervalStart><intervalEnd>80</intervalEnd></time>
      <position><lanelet ref="2"/></position>
    </goalState>
  </planningProblem>
  <planningProblem id="11">
    <initialState>
      <position><point><x>90</x><y>4</y></point></position>
      <orientation><exact>3.1416</exact></orientation>
      <time><exact>0</exact></time>
      <velocity><exact>4</exact></velocity>
      <yawRate><exact>0</exact></yawRate>
      <slipAngle><exact>0</exact></slipAngle>
    </initialState>
    <goalState>
      <time><intervalStart>0</intervalStart><intervalEnd>60</intervalEnd></time>
      <position><circle><radius>2</radius><center><x>20</x><y>4</y></center></circle></position>
    </goalState>
  </planningProblem>
</commonRoad>
